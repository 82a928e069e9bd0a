"""Deterministic threading of the engine's kernels (docs/engine.md, "Threads").

Every kernel that numba runs on several threads (``prange``, ``NUMBA_NUM_THREADS``) gives
results bit-identical to its serial twin, whatever the thread count:

- per-bubble and per-pair loops write disjoint elements (naturally deterministic);
- a per-bubble sum over pairs is added in the serial scatter's order, so the serial and the
  threaded kernels agree bit for bit. The forces and the film rates (the step's hot loops)
  *scatter by owner blocks* (:meth:`foamlab.engine.neighbors.PairList.owners`): the pair list,
  sorted by i, is cut at bubble boundaries into a few ranges, each owning its bubbles and
  their pairs as i. A pair whose j another owner holds (a cross pair: 1-5% of the pairs once
  the bubbles are in cell order) is computed by both owners: the owner of j adds it first
  (its bubbles' incoming terms, in pair order: all come from pairs listed before its own),
  then every owner scatters its own pairs, as the serial loop would. The other sums (free
  surfaces, gas bulk) are *gathers*: the pair pass stores each pair's term, then every
  bubble adds the terms of its pairs in pair-list order
  (:meth:`foamlab.engine.neighbors.PairList.incidence`);
- a scalar sum (energy, virial, gas-bulk means) is cut into blocks of :data:`PAIR_BLOCK`
  pairs (or :data:`BUBBLE_BLOCK` bubbles), a number that depends on the size only, summed
  block by block and the block sums added in block order; the serial kernels sum the same
  way, and with one block (every system below the block size) that is the plain running sum;
- maxima, minima and "all finite" are exact whatever the order.

So the choice of kernel (:func:`threaded`) may depend on the thread count and the size
without changing a bit: small systems keep the serial kernels, which cost less there.

The threads run on numba's TBB layer where the ``tbb`` package is installed (a dependency
on Linux x86_64: :func:`_load_tbb` makes its library loadable), else on OpenMP; the results
are the same bits on either. TBB's idle workers spin briefly, then sleep, and a parallel region
after a pause measured 3-45 us to start against 80-180 us on OpenMP (docs/engine.md, "The
threading layer, and idle threads"). On OpenMP idle threads sleep (``OMP_WAIT_POLICY=PASSIVE``
unless the environment sets it, before numba loads its OpenMP threading layer): with OpenMP's
default (spin, then sleep) a parallel region measured 12-23 ms instead of 0.2 ms at 10^5
bubbles whenever another process shared the cores, because the spinning thread takes the time
slices of the thread that runs the serial part of the step (docs/benchmarks.md, "Threads").
``GOMP_SPINCOUNT=20000`` (then no policy is set here) spins instead, for cores a run has to
itself (docs/benchmarks.md, "Threads, sixth round").
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading


def _load_tbb() -> str | None:
    """Make numba's TBB threading layer loadable: the ``tbb`` package (a dependency on Linux
    x86_64) puts ``libtbb.so.12`` into ``<prefix>/lib``, where numba's layer, linked to it by
    name without a search path, does not look. Loading it first (globally) lets numba find it
    and, by its own order of preference, choose TBB. Left alone where the environment names
    a threading layer TBB cannot be (``NUMBA_THREADING_LAYER=omp`` keeps OpenMP). Returns the
    library's path, or None."""
    if not sys.platform.startswith("linux"):
        return None
    if os.environ.get("NUMBA_THREADING_LAYER", "default").lower() not in (
            "default", "tbb", "safe", "threadsafe"):
        return None
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        path = os.path.join(prefix, "lib", "libtbb.so.12")
        if os.path.exists(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            except OSError:
                return None
            return path
    return None


# TBB's idle workers spin briefly, then sleep, and wake in 3-45 us where OpenMP's sleeping
# threads (PASSIVE, below) took 80-180 us on a 2-core virtual machine (docs/benchmarks.md,
# "TBB and the fused step loops, eighth round")
TBB_LIBRARY = _load_tbb()

# before numba's OpenMP layer is loaded (on the first parallel kernel or thread-count call):
# libgomp reads the policy once, when it is loaded. A spin count set in the environment
# (GOMP_SPINCOUNT, for cores the run has to itself) is left to act: PASSIVE would override it.
if "GOMP_SPINCOUNT" not in os.environ:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402

PAIR_BLOCK = 1 << 15  # pairs per block of a scalar sum over pairs
BUBBLE_BLOCK = 1 << 15  # bubbles per block of a scalar sum (or max) over bubbles

# Sizes from which the threaded kernels are used when more than one thread is allowed: below,
# a kernel's threaded start-up (waking the sleeping threads: 30-50 us per parallel region
# measured on a 2-core virtual machine; 80-135 us in a later round, by
# benchmarks/machine_threads.py) and the threaded path's extra work cost more than the
# second thread saves. With the earlier minima (8000 pairs and bubbles, 30 000 values) the
# paper preset (2D, N = 3000, whose preparation lists 8000-10 000 pairs) took the threaded
# kernels in a fifth of its calls and ran 1.3x slower on 2 threads than on 1
# (docs/benchmarks.md "Threads, fifth round"). ``FOAMLAB_THREAD_MINIMA="pairs,bubbles,values"``
# sets them for another machine (the results do not depend on them, only the speed).
THREAD_MINIMA_VAR = "FOAMLAB_THREAD_MINIMA"
DEFAULT_MINIMA = (100_000, 40_000, 80_000)


def _minima() -> tuple[tuple[int, int, int], str | None]:
    """The minima from the environment, and the message for a value that is not three
    positive integers (then the defaults, and every run refuses to start: :class:`use_threads`
    raises it, the command line exits 2 with it)."""
    raw = os.environ.get(THREAD_MINIMA_VAR, "").strip()
    if not raw:
        return DEFAULT_MINIMA, None
    try:
        vals = tuple(int(v) for v in raw.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or min(vals) < 1:
        return DEFAULT_MINIMA, (f"{THREAD_MINIMA_VAR}: three positive integers "
                                f"'pairs,bubbles,values' expected, got {raw!r}")
    return vals, None  # type: ignore[return-value]


(MIN_PAIRS, MIN_BUBBLES, MIN_VALUES), MINIMA_ERROR = _minima()  # (values: flat loops)


# owner blocks per thread of the threaded scatters: the speed only. One a thread measured
# 1.00-1.06x faster steps than two on two threads (2D and 3D, euler and pc2, N = 10^5 to 10^6,
# docs/benchmarks.md "Twenty-second round"), and halves the cross pairs on many cores
OWNERS_PER_THREAD = 1


def owner_count(n_pairs: int, k: int) -> int:
    """Owner blocks of a threaded scatter on ``k`` threads (at most one per sum block of
    :data:`PAIR_BLOCK` pairs). More owners could balance the threads better but make more
    pairs cross from one owner to another, each computed twice (3D, N = 10^5: 5% of the
    pairs with 4 owners, 10% with 8, 20% with 16). The choice sets the speed only, never a
    result."""
    return max(1, min(n_blocks(n_pairs, PAIR_BLOCK), OWNERS_PER_THREAD * max(1, int(k))))


def n_blocks(size: int, block: int) -> int:
    """Number of blocks of a fixed-partition sum over ``size`` terms (at least 1)."""
    return max(1, -(-int(size) // block))


# The count set by the innermost :class:`use_threads` of the calling thread. The kernel choice
# reads it instead of asking numba (``numba.get_num_threads`` costs microseconds, several times
# per evaluation: a measurable share of a step at a few thousand bubbles); outside any
# ``use_threads`` numba is asked. The choice only decides the speed, never the result.
_local = threading.local()


def threading_layer() -> str:
    """The threading layer numba runs the threaded kernels on ("tbb", "omp" or "workqueue"),
    once a threaded kernel has run in this process; before that, the layer it would choose
    ("tbb" where :data:`TBB_LIBRARY` was loaded and the environment names no other)."""
    try:
        return numba.threading_layer()
    except ValueError:  # no threaded kernel has run yet
        want = os.environ.get("NUMBA_THREADING_LAYER", "default").lower()
        if want in ("tbb", "omp", "workqueue"):
            return want
        return "tbb" if TBB_LIBRARY else "omp"


def threads() -> int:
    """The thread count numba's parallel kernels use now (``numba.set_num_threads``)."""
    k = getattr(_local, "k", None)
    return numba.get_num_threads() if k is None else k


def threaded(size: int, minimum: int) -> bool:
    """Use the threaded kernel for a loop of ``size`` items? (more than one thread allowed and
    the loop long enough; the result is the same either way)."""
    if size < minimum:
        return False
    k = getattr(_local, "k", None)
    return (numba.get_num_threads() if k is None else k) > 1


@numba.njit(parallel=True, cache=True)
def _zero_par(af):
    n = af.shape[0]
    for b in numba.prange((n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK):
        af[b * BUBBLE_BLOCK:min(n, (b + 1) * BUBBLE_BLOCK)] = 0.0


def zero(a) -> None:
    """``a[...] = 0.0`` in place, on threads for a C-contiguous array from
    :data:`MIN_VALUES` values (the same zeros; a step's force and rate arrays: on two threads
    1.3-1.7x faster at 10^5 bubbles and 2.1-2.8x at 10^6 here, where one core's memset does
    not fill the memory bandwidth)."""
    if threaded(a.size, MIN_VALUES) and a.flags.c_contiguous:
        _zero_par(a.reshape(-1))  # (a view: the array is contiguous)
    else:
        a[...] = 0.0


def max_threads() -> int:
    """The most threads a run may ask for in this process (``NUMBA_NUM_THREADS``, by default
    the machine's cores)."""
    return int(numba.config.NUMBA_NUM_THREADS)


class use_threads:  # noqa: N801 - used like a function: ``with use_threads(k): ...``
    """Run the engine's kernels on ``k`` threads inside the block (numba's setting is per
    calling thread), restoring the previous count after. ``k`` above :func:`max_threads`
    raises ValueError naming the limit."""

    def __init__(self, k: int):
        if MINIMA_ERROR:
            raise ValueError(MINIMA_ERROR)
        k = int(k)
        if not 1 <= k <= max_threads():
            raise ValueError(f"resources.threads: at most {max_threads()} here (the cores, or "
                             f"NUMBA_NUM_THREADS), at least 1; got {k}")
        self.k = k
        self.prev: int | None = None
        self.prev_local: int | None = None

    def __enter__(self):
        self.prev_local = getattr(_local, "k", None)
        _local.k = self.k
        if self.k > 1:
            # one thread needs nothing of numba: no threaded kernel is chosen, and numba's
            # thread pool is not started (a one-thread run is the process it was before)
            self.prev = numba.get_num_threads()
            numba.set_num_threads(self.k)
        return self

    def __exit__(self, *exc):
        if self.prev is not None:
            numba.set_num_threads(self.prev)
            self.prev = None
        _local.k = self.prev_local
        return False
