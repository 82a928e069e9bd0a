"""G* is reproducible to the bit: the same packing gives the same spectrum on every run.

The rational Krylov solver's basis depends only on the problem (not on measured timings), so
two runs agree bit for bit however fast or slow the machine is at the time.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from foamlab.engine.minimize import fire_relax
from foamlab.engine.prepare import generated_state
from foamlab.engine.rheology import complex_modulus, gstar_spectrum, response_matrices


@pytest.fixture(scope="module")
def relaxed_state():
    st = generated_state(1, 2, 300, 0.006, 0.21, 0.1, 0.9)
    fire_relax(st.x, st.rad, st.box, 0.006, ftol=1e-10)
    return st


def _fake_clock(step: float, power: float):
    """A perf_counter whose k-th reading is ``step * k**power``: a machine that slows down or
    speeds up while it works."""
    counter = itertools.count()
    return lambda: 1000.0 + step * next(counter) ** power


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
def test_krylov_spectrum_independent_of_timing(relaxed_state, damping, monkeypatch):
    st = relaxed_state
    mats = response_matrices(st.x, st.rad, st.box, f0=0.006, damping=damping)
    omega = np.logspace(-5, 1, 40)
    runs = []
    for step, power in ((1e-7, 1.0), (10.0, 0.5), (1e-3, 3.0), (0.0, 1.0)):
        monkeypatch.setattr(time, "perf_counter", _fake_clock(step, power))
        runs.append(complex_modulus(mats, omega, method="krylov"))
    monkeypatch.undo()
    runs.append(complex_modulus(mats, omega, method="krylov"))
    for other in runs[1:]:
        assert np.array_equal(runs[0], other)  # bit for bit, not merely close
    ref = complex_modulus(mats, omega, method="lu")
    assert np.allclose(runs[0], ref, rtol=1e-10, atol=0)


@pytest.mark.parametrize("method", ["auto", "krylov", "lu", "modal"])
def test_two_probes_of_the_same_state_are_identical(relaxed_state, method):
    st = relaxed_state
    omega = np.logspace(-4, 1, 30)
    a, b = (gstar_spectrum(st.x, st.rad, st.box, f0=0.006, omega=omega, method=method)
            .to_dict() for _ in range(2))
    assert a == b
