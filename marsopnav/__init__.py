"""marsopnav: physically based rendering dataset factory for optical navigation around Mars.

The stages are sub-packages, in the order the data flows: ``marsopnav.scenes`` -> ``marsopnav.renderer`` ->
``marsopnav.datasets`` -> ``marsopnav.model`` -> ``marsopnav.nav`` -> ``marsopnav.fidelity``. This top-level package
holds the configuration, the command line and the Python API (:mod:`marsopnav.api`):

.. code-block:: python

    import marsopnav
    frame = marsopnav.render_image(None, overrides={"camera.resolution_px": [128, 128]})

``import marsopnav`` stays cheap (no Mitsuba, no torch): the API's names are attributes resolved on first use.
"""

import functools
import hashlib
import importlib
import subprocess
from pathlib import Path

__version__ = "0.1.0"


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The git commit of the checkout this package runs from (``git rev-parse HEAD``), with ``+dirty-<12 hex>`` when
    tracked files are modified (the first 12 hex digits of the sha256 of ``git diff HEAD``, so two dirty trees can be
    told apart), or None when this file is not tracked by a git checkout (an installed wheel, also one inside
    another repository) or without git. Recorded beside ``__version__`` in shards, manifests and model cards, so
    two datasets can be traced to the code that made them. ``--no-optional-locks``: never takes the index lock (many
    render workers call it at once in a checkout where someone may be committing)."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "--no-optional-locks", *args], cwd=here, capture_output=True, timeout=10)

    try:
        if git("ls-files", "--error-unmatch", Path(__file__).name).returncode != 0:
            return None  # not this package's own checkout
        head = git("rev-parse", "HEAD")
        if head.returncode != 0 or not head.stdout.strip():
            return None
        diff = git("diff", "HEAD", "--binary")
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.decode().strip()
    if diff.returncode == 0 and diff.stdout.strip():
        commit += "+dirty-" + hashlib.sha256(diff.stdout).hexdigest()[:12]
    return commit


#: Public names and the module each comes from, imported on first access. A stage adds its API the same way:
#: one line here, e.g. ``"train": "marsopnav.model.api"``, the function living in that stage.
_LAZY = {
    "render_image": "marsopnav.api",
    "render_job": "marsopnav.api",
    "load_job": "marsopnav.api",
    "open_dataset": "marsopnav.api",
    "read_trajectory": "marsopnav.api",
    "Frame": "marsopnav.api",
    "nav_eval": "marsopnav.nav.api",
    "train": "marsopnav.model.api",
    "predict": "marsopnav.model.api",
    "MarsOpNavError": "marsopnav.scenes.errors",
    "UserInputError": "marsopnav.scenes.errors",
    "DataError": "marsopnav.scenes.errors",
}

__all__ = ["__version__", "git_commit", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'marsopnav' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
