"""Thread control of the bundled OpenBLAS for the G* solvers.

The sparse solvers (SuperLU factorisations, tall-skinny Krylov products and QR) issue many
small BLAS/LAPACK calls; a threaded OpenBLAS spends its time spinning on them. Measured on a
loaded 2-core machine: a 6000-dof complex LU took 5 s threaded vs 50 ms serial, a 6000 x 32 QR
0.4 s vs 2 ms. The dense modal solver (one O(m^3) eigen-decomposition) runs threaded.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
from pathlib import Path

import numpy as np
import scipy


@contextlib.contextmanager
def serial_blas():
    """Run the enclosed BLAS/LAPACK calls (SuperLU's and numpy's OpenBLAS) on one thread.

    Restores the previous thread counts on exit. No-op where the bundled OpenBLAS libraries
    are not found (other BLAS builds).
    """
    libs = openblas_thread_controls()
    old = [get() for get, _ in libs]
    for _, set_threads in libs:
        set_threads(1)
    try:
        yield
    finally:
        for (_, set_threads), n in zip(libs, old, strict=True):
            set_threads(n)


@functools.lru_cache(maxsize=1)
def openblas_thread_controls():
    """``[(get_num_threads, set_num_threads)]`` of scipy's and numpy's bundled OpenBLAS."""
    found = []
    for pkg, suffixes in ((scipy, ("", "64_")), (np, ("64_", ""))):
        libdir = Path(pkg.__file__).resolve().parent.parent / f"{pkg.__name__}.libs"
        for path in sorted(libdir.glob("libscipy_openblas*.so*")):
            try:
                lib = ctypes.CDLL(str(path))
            except OSError:
                continue
            for suf in suffixes:
                get = getattr(lib, f"scipy_openblas_get_num_threads{suf}", None)
                put = getattr(lib, f"scipy_openblas_set_num_threads{suf}", None)
                if get is not None and put is not None:
                    get.restype = ctypes.c_int
                    put.argtypes = [ctypes.c_int]
                    found.append((get, put))
                    break
    return found
