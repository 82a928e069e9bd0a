"""The study's measures: the reference's <R> between two of its steps with the same N is
interpolated (smooth there), N, z and the jumps of <R> at removals are held; the page and the
panel lead with the measures that converge."""

import numpy as np
import pytest

from foamlab.studies.accuracy import reference_at
from foamlab.studies.accuracy.page import HELP, PANELS, render

from .test_page import STUDY


def dense():
    # steps at t* = 0, 1, 2, 3; a removal between t* = 1 and 2 (N 10 -> 9, <R> jumps up)
    return {"t_star": np.array([0.0, 1.0, 2.0, 3.0]), "N": np.array([10.0, 10, 9, 9]),
            "mean_R": np.array([1.0, 1.1, 1.3, 1.4]), "z": np.array([4.0, 4.2, 4.1, 4.3])}


def test_mean_R_is_interpolated_between_steps_of_equal_N_and_held_across_a_removal():
    b = reference_at(dense(), np.array([0.5, 1.5, 2.25, 3.0, 9.0, -1.0]))
    # within equal N: linear (a smooth <R> is then exact to second order in the step)
    assert b["mean_R"][0] == pytest.approx(1.05)
    assert b["mean_R"][2] == pytest.approx(1.325)
    # across the removal: the last step's value (the jump stays sharp)
    assert b["mean_R"][1] == 1.1
    # at a step, past the end and before the start: the step's value
    assert b["mean_R"][3] == 1.4 and b["mean_R"][4] == 1.4 and b["mean_R"][5] == 1.0
    # N and z are step functions: always held
    assert b["N"].tolist() == [10, 10, 9, 9, 9, 10]
    assert b["z"].tolist() == [4.0, 4.2, 4.1, 4.3, 4.3, 4.0]


def test_the_page_leads_with_the_convergent_measures_and_explains_each():
    cols = [c for c, _ in PANELS]
    assert cols[:2] == ["err_mean_R_same_N", "dt_star_removal"]
    assert set(cols) == {"err_mean_R_same_N", "dt_star_removal", "err_mean_R", "err_N",
                         "err_z"}
    page = render(STUDY, "study")
    for c in cols:
        assert HELP[c] in page.replace("&#x27;", "'")
    assert page.index('id="plot-err_mean_R_same_N"') < page.index('id="plot-err_mean_R"')
    assert "quantised" in page
