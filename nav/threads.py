"""One BLAS thread around the navigation filter's small linear algebra.

The filter makes many 3 x 3 to 12 x 12 LAPACK calls; with the default OpenBLAS thread pool they spent most of
their time handing work to idle threads on a shared machine (100 limb filter steps of
:func:`marsopnav.nav.evaluate.run_filter`: 7.0 s with the default threads, 2.3 s with one, at load 8 on 2 cores, a
one-off profile). Environment variables (``OPENBLAS_NUM_THREADS``) act only before NumPy is imported, so
:func:`single_blas_thread` sets the pools of the BLAS libraries already loaded at run time and restores them after:
with ``threadpoolctl`` when it is installed, else through OpenBLAS's own ``*openblas_set_num_threads*`` entry points
(NumPy's and SciPy's wheels each bundle an OpenBLAS, with prefixed and 64-bit-suffixed names), found in
``/proc/self/maps``. Where neither is available (another BLAS, another OS) it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools

_SUFFIXES = ("", "_", "64_", "_64_")
_PREFIXES = ("openblas", "scipy_openblas")


def _openblas_pools() -> list[tuple]:
    """``(get, set)`` ctypes functions of every OpenBLAS mapped into this process (none: ``[]``)."""
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    pools = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in _PREFIXES:
            for suffix in _SUFFIXES:
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                    pools.append((get, put))
                    break
            else:
                continue
            break
    return pools


@functools.lru_cache(maxsize=1)
def _cached_pools() -> tuple:
    import numpy  # noqa: F401  (both bundled OpenBLAS libraries loaded before the maps are read)
    import scipy.linalg  # noqa: F401

    return tuple(_openblas_pools())


@contextlib.contextmanager
def single_blas_thread():
    """Run the enclosed code with one BLAS thread, restoring the previous counts after (module docstring)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        threadpool_limits = None
    if threadpool_limits is not None:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
        return
    pools = _cached_pools()
    before = [get() for get, _ in pools]
    for _, put in pools:
        put(1)
    try:
        yield
    finally:
        for (_, put), n in zip(pools, before):
            put(n)


def blas_thread_counts() -> list[int]:
    """The current thread count of each OpenBLAS found (for tests and reports)."""
    return [get() for get, _ in _cached_pools()]
