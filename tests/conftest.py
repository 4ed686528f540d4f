"""Shared fixtures: one Mitsuba variant per parameter, skipped cleanly where its back end is missing.

One BLAS thread per test process (set before NumPy is first imported; a value already in the environment wins): the
suite's linear algebra is small (3 x 3 to 12 x 12 filters, per-pixel fits), where OpenBLAS's thread pool only spins,
and the suite runs in two processes on a 2-core machine (``make test``: pytest-xdist). The UKF linear-case test of
tests/test_nav.py took 36 s of CPU with the default pool and 9.4 s with one thread (load 11, one run each).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from marsopnav.renderer import variants  # noqa: E402  (after the thread counts: it imports NumPy)

SHARED = Path(__file__).resolve().parents[2] / "shared"


def _available(variant: str) -> tuple[bool, str]:
    if variant == "scalar_spectral":
        return True, ""
    if variant == "llvm_ad_spectral":
        return variants.llvm_status()
    return variants.cuda_status()


@pytest.fixture(params=["scalar_spectral", "llvm_ad_spectral", "cuda_ad_spectral"])
def variant(request):
    """Each spectral variant in turn; the JIT state and scene cache are reset afterwards."""
    ok, why = _available(request.param)
    if not ok:
        pytest.skip(f"{request.param} unavailable: {why}")
    yield request.param
    _reset_jit()


@pytest.fixture
def fast_variant():
    """The fastest variant available here (LLVM where it loads, else scalar)."""
    ok, _ = variants.llvm_status()
    yield "llvm_ad_spectral" if ok else "scalar_spectral"
    _reset_jit()


def _reset_jit():
    import drjit as dr

    from marsopnav.renderer.render import clear_scene_cache

    clear_scene_cache()
    dr.sync_thread()
    dr.flush_malloc_cache()


@pytest.fixture
def shared_dir():
    """``../shared`` next to the repository; tests using it skip when it is absent (a user's clone)."""
    if not SHARED.exists():
        pytest.skip("../shared is absent")
    return SHARED
