"""Reading render configurations and changing them key by key: TOML files, dotted keys, error messages.

One code path sets a dotted key (:func:`set_key`): ``--set`` overrides (:func:`apply_overrides`), base files merged
under a job (:func:`merge_tables`) and a job's per-sample dispersions all go through it, so setting one key of an
exclusive pair (:data:`marsopnav.renderer.config_schema.EXCLUSIVE_KEYS`, e.g. ``camera.focal_length_mm``) drops
the other (``camera.fov_deg``) everywhere alike.

``--set`` values are TOML values: ``--set camera.fov_deg=30``, ``--set camera.resolution_px=[128,128]``,
``--set scene.albedo_map='"none"'`` or plain ``scene.albedo_map=none`` (a bare word is a string).
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from .config_schema import EXCLUSIVE_KEYS, ConfigError

#: The tables of a render configuration (merged key by key; other tables are replaced whole).
RENDER_TABLES = ("scene", "camera", "render", "sensor", "optics")


def format_validation_error(exc: ValidationError, source: str = "", prefix: tuple = ()) -> str:
    """One line per problem: ``source: table.key = value: what is wrong`` (``prefix`` heads every location)."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in (*prefix, *err["loc"]) if not str(p).startswith("function-after"))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "finite_number":
            msg = "not a finite number"
        value = err.get("input")
        shown = "" if isinstance(value, dict) or err["type"] == "missing" else f" = {value!r}"
        where = f"{loc}{shown}: " if loc and not msg.startswith(f"{loc}.") else ""
        lines.append(f"{source + ': ' if source else ''}{where}{msg}")
    return "\n".join(lines)


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML (``30``, ``[1, 2]``, ``"x"``, ``nan``), else the bare text as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _drop(data: dict, dotted: str) -> None:
    *parents, leaf = dotted.split(".")
    node = data
    for p in parents:
        node = node.get(p)
        if not isinstance(node, dict):
            return
    node.pop(leaf, None)


def set_key(data: dict, dotted: str, value, origin: str = "config") -> None:
    """Set ``dotted`` (``camera.fov_deg``) in the raw config ``data`` in place, creating tables on the way; the
    other key of an exclusive pair is dropped. :class:`ConfigError` (naming ``origin``) when a parent is no table."""
    parts = [p for p in dotted.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"{origin}: empty key")
    dotted = ".".join(parts)
    for a, b in EXCLUSIVE_KEYS:
        if dotted == a or dotted.startswith(a + "."):
            _drop(data, b)
        elif dotted == b or dotted.startswith(b + "."):
            _drop(data, a)
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{origin}: {p} is not a table")
        node = nxt
    node[parts[-1]] = value


def merge_tables(base: dict, overlay: dict, tables=RENDER_TABLES) -> dict:
    """``base`` with ``overlay``'s keys set one by one (:func:`set_key`) in the named tables; other tables are
    replaced whole."""
    out = copy.deepcopy(base)

    def walk(prefix, node):
        for k, v in node.items():
            if isinstance(v, dict) and v:
                walk(prefix + [k], v)
            else:
                set_key(out, ".".join(prefix + [k]), copy.deepcopy(v), "merge")

    for table, values in overlay.items():
        if table in tables and isinstance(values, dict):
            walk([table], values)
        else:
            out[table] = copy.deepcopy(values)
    return out


def apply_overrides(data: dict, overrides: list[str] | Mapping[str, Any]) -> dict:
    """A copy of the raw config ``data`` with ``key.path=value`` overrides (TOML values, as ``--set`` gives them)
    or a mapping ``{key.path: Python value}`` (the Python API's) applied (:func:`set_key`)."""
    out = copy.deepcopy(data)
    if isinstance(overrides, Mapping):
        for key, value in overrides.items():
            set_key(out, key, copy.deepcopy(value), f"override {key!r}")
        return out
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. camera.fov_deg=30")
        key, text = item.split("=", 1)
        set_key(out, key, parse_value(text.strip()), f"--set {item!r}")
    return out


def read_toml(path: Path) -> dict:
    """Read a TOML file; :class:`ConfigError` names the file and the line on failure."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"config file {path} does not exist")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc}") from None
