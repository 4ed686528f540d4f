"""Choosing and activating the Mitsuba variant.

``render.variant = "auto"`` picks ``llvm_ad_spectral`` when Dr.Jit can load libLLVM 17 or newer (older LLVMs
abort inside Dr.Jit: "Cannot select: fmaximum"), else ``scalar_spectral`` with a one-line warning saying why and
how to get the fast one. ``cuda_ad_spectral`` is used only when asked for, and only with a GPU present.
"""

from __future__ import annotations

import functools
import re
import sys
import warnings

from marsopnav.scenes.errors import MarsOpNavError

VARIANTS = ("auto", "llvm_ad_spectral", "cuda_ad_spectral", "scalar_spectral")
MIN_LLVM = (17, 0, 0)


class VariantUnavailable(MarsOpNavError, RuntimeError):
    """The requested Mitsuba variant cannot run on this machine (exit status 3: the machine, not the input)."""

    exit_code = 3


@functools.lru_cache(maxsize=1)
def llvm_status() -> tuple[bool, str]:
    """Whether Dr.Jit's LLVM back end is usable, and why not (empty when it is)."""
    import drjit as dr

    try:
        if not dr.has_backend(dr.JitBackend.LLVM):
            return False, "Dr.Jit found no libLLVM"
        version = tuple(dr.detail.llvm_version())
    except Exception as exc:  # noqa: BLE001 - any failure means the back end is unusable
        return False, f"Dr.Jit's LLVM back end failed to start ({exc})"
    if version < MIN_LLVM:
        return False, f"Dr.Jit loaded LLVM {'.'.join(map(str, version))}, but Mitsuba needs LLVM 17 or newer"
    return True, ""


@functools.lru_cache(maxsize=1)
def cuda_status() -> tuple[bool, str]:
    """Whether Dr.Jit's CUDA back end is usable, and why not."""
    import drjit as dr

    try:
        if dr.has_backend(dr.JitBackend.CUDA):
            return True, ""
    except Exception as exc:  # noqa: BLE001
        return False, f"Dr.Jit's CUDA back end failed to start ({exc})"
    return False, "no CUDA GPU found"


def resolve_variant(requested: str = "auto") -> str:
    """The Mitsuba variant to use for ``render.variant = requested`` (warns once on fallback)."""
    if requested not in VARIANTS:
        raise VariantUnavailable(f"render.variant = {requested!r}: expected one of {', '.join(VARIANTS)}")
    if requested == "scalar_spectral":
        return requested
    if requested == "cuda_ad_spectral":
        ok, why = cuda_status()
        if not ok:
            raise VariantUnavailable(f"render.variant = 'cuda_ad_spectral' is unavailable: {why}")
        return requested
    ok, why = llvm_status()
    if ok:
        return "llvm_ad_spectral"
    if requested == "llvm_ad_spectral":
        raise VariantUnavailable(
            f"render.variant = 'llvm_ad_spectral' is unavailable: {why}. "
            "Install LLVM 17+ (Debian/Ubuntu: sudo apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH."
        )
    _warn_fallback(why)
    return "scalar_spectral"


@functools.cache
def _warn_fallback(why: str) -> None:
    warnings.warn(
        f"marsopnav: using the slow scalar_spectral renderer because {why}; "
        "for llvm_ad_spectral install libllvm19 (sudo apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH",
        RuntimeWarning,
        stacklevel=3,
    )


def activate(requested: str = "auto"):
    """Resolve and set the Mitsuba variant; returns the ``mitsuba`` module. Mitsuba's log lines lose their colour
    codes when stderr is not a terminal (a log file or a pipe)."""
    import mitsuba as mi

    variant = resolve_variant(requested)
    if mi.variant() != variant:
        mi.set_variant(variant)
        if not sys.stderr.isatty():
            _plain_log(mi)
    return mi


_PLAIN: list = []


def _plain_log(mi) -> None:
    """Replace Mitsuba's colouring stream appender by one writing plain lines to stderr (once per process)."""
    if _PLAIN:
        return
    ansi = re.compile(r"\x1b\[[0-9;]*m")

    class PlainAppender(mi.Appender):
        def append(self, level, text):
            sys.stderr.write(ansi.sub("", text).rstrip("\n") + "\n")

        def log_progress(self, progress, name, formatted, eta, ptr=None):
            pass

    _PLAIN.append(PlainAppender())  # kept alive here: the logger holds only a reference
    logger = mi.logger()
    logger.clear_appenders()
    logger.add_appender(_PLAIN[0])
