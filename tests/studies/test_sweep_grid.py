"""The sweep grid: product order, zipped axes, dotted paths, errors naming the grid entry,
the size limit; the table's numbers."""

from __future__ import annotations

import math

import pytest

from foamlab.studies.sweep import (
    GridError,
    csv_text,
    expand,
    expand_scenes,
    point_row,
    sweep_columns,
    t_star_at_ratio,
)
from tests.scenes import tiny_coarsening


def fields(exc: GridError) -> list[str]:
    return [f for f, _ in exc.errors]


def test_product_in_grid_order_last_axis_fastest():
    pts = expand({"phi": [0.86, 0.9], "seed": [1, 2, 3]})
    assert [p.index for p in pts] == list(range(6))
    assert [(p.values["phi"], p.values["seed"]) for p in pts] == [
        (0.86, 1), (0.86, 2), (0.86, 3), (0.9, 1), (0.9, 2), (0.9, 3)]
    assert pts[4].label == "phi=0.9_seed=2" and pts[4].folder == "004-phi=0.9_seed=2"


def test_zip_is_one_axis_placed_where_its_key_is():
    pts = expand({"zip": {"seed": [1, 2], "physics.epsilon": [0.01, 0.02]}, "phi": [0.8, 0.9]})
    assert [p.values for p in pts] == [
        {"seed": 1, "physics.epsilon": 0.01, "phi": 0.8},
        {"seed": 1, "physics.epsilon": 0.01, "phi": 0.9},
        {"seed": 2, "physics.epsilon": 0.02, "phi": 0.8},
        {"seed": 2, "physics.epsilon": 0.02, "phi": 0.9}]
    two = expand({"zip": [{"a": [1, 2]}, {"b": [3, 4]}]})
    assert len(two) == 4


def test_dotted_paths_and_list_entries_reach_nested_fields():
    base = tiny_coarsening()
    pts = expand_scenes(base, {"physics.epsilon": [0.01, 0.03],
                               "stages[2].until.t_star": [7.0], "stages.2.until.n_below": [30]})
    assert len(pts) == 2
    for p, scene in pts:
        assert scene.physics.epsilon == p.values["physics.epsilon"]
        assert scene.stages[2].until.t_star == 7.0 and scene.stages[2].until.n_below == 30
        assert scene.name == f"tiny scene [{p.label}]"
        assert scene.seed == base["seed"]  # untouched fields as in the base
    # an optional block the base leaves out is started by the grid
    (p, scene), = expand_scenes(base, {"probes.gstar.at_t_star": [[1.0, 2.0]]})
    assert scene.probes.gstar.at_t_star == [1.0, 2.0]


def test_bad_values_are_named_by_their_grid_entry():
    with pytest.raises(GridError) as e:
        expand_scenes(tiny_coarsening(), {"phi": [0.86, 2.0],
                                          "physics.epsilon": [0.1, 0.2, -1, "x"]})
    assert sorted(fields(e.value)) == ["grid.phi[1]", "grid.physics.epsilon[2]",
                                       "grid.physics.epsilon[3]"]
    with pytest.raises(GridError) as e:
        expand_scenes(tiny_coarsening(), {"zip": {"seed": [1, -2], "phi": [0.8, 0.9]}})
    assert fields(e.value) == ["grid.zip.seed[1]"]


def test_unknown_fields_and_bad_format_are_named():
    with pytest.raises(GridError) as e:
        expand_scenes(tiny_coarsening(), {"physics.eps": [1], "stages[9].until": [None],
                                          "phi": [0.8]})
    assert fields(e.value) == ["grid.physics.eps", "grid.stages[9].until"]
    assert "epsilon" in e.value.errors[0][1]  # the known fields are listed
    for grid, field in (({}, "grid"), ([1], "grid"), ({"phi": []}, "grid.phi"),
                        ({"phi": 0.9}, "grid.phi"), ({"Phi!": [1]}, "grid.Phi!"),
                        ({"zip": {"a": [1], "b": [1, 2]}}, "grid.zip"),
                        ({"phi": [1], "zip": {"phi": [2]}}, "grid.zip.phi")):
        with pytest.raises(GridError) as e:
            expand(grid)
        assert fields(e.value) == [field], grid
    with pytest.raises(GridError) as e:
        expand_scenes({**tiny_coarsening(), "n": -1}, {"phi": [0.8]})
    assert fields(e.value) == ["base.n"]


def test_size_limit_is_checked_before_expanding(monkeypatch):
    with pytest.raises(GridError) as e:
        expand({"a": list(range(1000)), "b": list(range(1000)), "c": list(range(1000))})
    (field, msg), = e.value.errors
    assert field == "grid" and "10" in msg and "at most 1000" in msg
    monkeypatch.setenv("FOAMLAB_MAX_SWEEP_POINTS", "3")
    with pytest.raises(GridError, match="at most 3"):
        expand({"a": [1, 2], "b": [1, 2]})
    assert len(expand({"a": [1, 2, 3]})) == 3


def test_t_star_at_ratio_interpolates_and_table_columns():
    rows = [{"t_star": 0.0, "mean_R_over_R_in": 1.0}, {"t_star": 1.0, "mean_R_over_R_in": 1.5},
            {"t_star": 2.0, "mean_R_over_R_in": 2.5}]
    assert t_star_at_ratio(rows, 2.0) == pytest.approx(1.5)
    assert t_star_at_ratio(rows[:2], 2.0) is None
    cols = sweep_columns(["phi", "seed"])
    assert cols[:6] == ["index", "label", "phi", "seed", "status", "run"]
    row = point_row(0, "phi=0.9_seed=1", {"phi": 0.9, "seed": 1}, "completed", "points/000",
                    {"stop_reason": "completed", "n_final": 5, "t_star_end": 2.0},
                    [{**r, "z": 4.0, "phi": 0.9, "pressure": 0.1} for r in rows])
    assert row["final_z"] == 4.0 and row["n_final"] == 5 and row["t_star_R2"] == 1.5
    text = csv_text(cols, [row])
    head, line = text.strip().split("\r\n")
    assert head.split(",") == cols
    cells = dict(zip(cols, line.split(","), strict=True))
    assert cells["phi"] == "0.9" and cells["removed"] == "nan" and float(cells["t_star_R2"]) == 1.5
    assert math.isnan(float(cells["wall_s"]))


def test_an_axis_that_repeats_a_value_is_refused():
    """Two equal entries of an axis make two points of the same scene: run twice, and counted
    as two independent seeds by the analysis. 1 and 1.0 are one value; a zip repeats only if
    every one of its lists does."""
    for grid, field in (({"phi": [0.9, 0.86, 0.9]}, "grid.phi[2]"),
                        ({"phi": [0.9], "seed": [1, 1.0]}, "grid.seed[1]"),
                        ({"zip": {"seed": [1, 1], "phi": [0.9, 0.9]}}, "grid.zip.seed[1]"),
                        ({"zip": [{"seed": [1, 2]}, {"n": [50, 50]}]}, "grid.zip[1].n[1]"),
                        ({"physics": [{"epsilon": 0.1}, {"epsilon": 0.1}]}, "grid.physics[1]")):
        with pytest.raises(GridError) as e:
            expand(grid)
        assert fields(e.value) == [field], grid
        assert "repeats entry" in e.value.errors[0][1]
    assert len(expand({"zip": {"seed": [1, 1], "phi": [0.9, 0.88]}})) == 2
    assert len(expand({"flag": [True, 1]})) == 2


def test_an_object_value_merges_into_the_base_block():
    """``{"physics": [{"epsilon": 0.02}]}`` changes epsilon only: the base's other physics
    fields stay (they were reset to the defaults when the object replaced the block)."""
    base = tiny_coarsening()
    base["physics"] = {**base.get("physics", {}), "r_min": 0.2, "epsilon": 0.01}
    ((_, scene),) = expand_scenes(base, {"physics": [{"epsilon": 0.02}]})
    assert scene.physics.epsilon == 0.02 and scene.physics.r_min == 0.2
    ((_, scene),) = expand_scenes(base, {"stages[2].until": [{"t_star": 0.3}]})
    assert scene.stages[2].until.t_star == 0.3
