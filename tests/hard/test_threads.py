"""Results are identical bit for bit whatever the thread count (numba, OpenMP, MKL,
OpenBLAS): the same two runs and their G* in subprocesses with 1 and 2 threads; and foams
large enough for the engine's threaded kernels (several reduction blocks; 2D and 3D, euler
and pc2 with gas_film) on 1, 2 and 3 threads (1 thread runs the serial kernels)."""

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
               "OPENBLAS_NUM_THREADS")


def _probe(threads: int, *extra: str) -> list[str]:
    env = dict(os.environ)
    env.update({v: str(threads) for v in THREAD_VARS})
    # foams of test size take the threaded kernels (the default minima are set for speed)
    env["FOAMLAB_THREAD_MINIMA"] = "8000,8000,30000"
    res = subprocess.run([sys.executable, str(TESTS / "hard" / "_thread_probe.py"), str(TESTS),
                          *extra], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout.strip().splitlines()


def _digest(threads: int) -> str:
    return _probe(threads)[-1]


def test_results_do_not_depend_on_the_thread_count():
    one, two = _digest(1), _digest(2)
    assert len(one) == 64
    assert one == two


def test_threaded_kernels_give_the_serial_bits():
    one, two, three = _probe(1, "big"), _probe(2, "big"), _probe(3, "big")
    assert one[-2] == "threaded=False"  # one thread: the serial kernels
    # several blocks, on threads, the forces and film rates scattered by owner blocks
    assert two[-2] == three[-2] == "threaded=True"
    assert len(one[-1]) == 64
    assert one[-1] == two[-1] == three[-1]
