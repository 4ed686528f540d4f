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
import importlib
import subprocess
from pathlib import Path

__version__ = "0.1.0"


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The git commit of this checkout (``git rev-parse HEAD``, with ``+dirty`` when tracked files are modified),
    or None outside a git checkout (an installed wheel) or without git. Recorded beside ``__version__`` in shards,
    manifests and model cards, so two datasets can be traced to the code that made them."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if head.returncode != 0 or not head.stdout.strip():
            return None
        status = ["git", "status", "--porcelain", "--untracked-files=no"]
        dirty = subprocess.run(status, cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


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
