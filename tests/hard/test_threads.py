"""Results are identical bit for bit whatever the thread count (numba, OpenMP, MKL,
OpenBLAS): the same two runs and their G* in subprocesses with 1 and 2 threads."""

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
               "OPENBLAS_NUM_THREADS")


def _digest(threads: int) -> str:
    env = dict(os.environ)
    env.update({v: str(threads) for v in THREAD_VARS})
    res = subprocess.run([sys.executable, str(TESTS / "hard" / "_thread_probe.py"), str(TESTS)],
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout.strip().splitlines()[-1]


def test_results_do_not_depend_on_the_thread_count():
    one, two = _digest(1), _digest(2)
    assert len(one) == 64
    assert one == two
