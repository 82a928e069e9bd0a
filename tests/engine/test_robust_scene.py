"""Scenes are validated strictly (types, meaningless extremes, never-ending stages), every
field is documented in the JSON Schema, and a run that cannot go on ends cleanly: a
non-finite state stops as "unstable", a wall-time limit as "time_limit" with a checkpoint,
and long G* probes keep emitting progress."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from foamlab.cli import main
from foamlab.engine.errors import IntegrationStopped, NonFiniteState
from foamlab.engine.neighbors import PairList, _build_cells
from foamlab.engine.simulation import Simulation
from foamlab.runner import run, stream
from foamlab.scene import SceneError, load_scene, scene_schema

FULL = {
    "name": "full", "seed": 1, "dim": 2, "n": 40, "phi": 0.9,
    "radius": {"mean": 0.006, "cv": 0.2},
    "physics": {"epsilon": 0.01, "r_min": 0.1, "mu0": 1.0, "sigma0": 1.0,
                "gas_bulk_ratio": 0.1},
    "integrator": {"method": "pc2", "tol": 1e-5, "dt_initial": 1e-2, "dt_min": 1e-10,
                   "dt_max": 1e6, "skin": 0.5},
    "stages": [
        {"effects": ["elastic", "compress"],
         "compress": {"phi_start": 0.5, "phi_target": 0.9, "rate": 1.0}},
        {"effects": ["elastic", "shear"], "shear": {"gamma0": 0.01, "omega": 0.1},
         "until": {"t": 5.0, "steps": 10, "relaxed": {"rtol": 1e-5, "window": 5}}},
        {"effects": ["elastic", "shear"], "shear": {"rate": 1e-3}, "until": {"t": 5.0}},
        {"effects": ["elastic", "gas_film"], "until": {"t_star": 1.0, "n_below": 2}},
    ],
    "probes": {"gstar": {"at_t_star": [0, 1], "omega": {"min": 1e-3, "max": 1.0,
                                                        "points": 8}, "relax_ftol": 1e-8}},
    "output": {"series_dt_star": 0.1, "series_dt": 0.5, "snapshots": 3,
               "radius_pdf": {"bins": 10}},
    "limits": {"wall_s": 100.0},
}


def _numeric_paths(node, prefix=()):
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, v in items:
        path = (*prefix, key)
        if isinstance(v, bool):
            continue
        if isinstance(v, int | float):
            yield path
        elif isinstance(v, dict | list):
            yield from _numeric_paths(v, path)


def _loc(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else ("." if out else "") + p
    return out


def _with(path, value):
    sc = copy.deepcopy(FULL)
    node = sc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return sc


NUMERIC = list(_numeric_paths(FULL))


def test_the_full_scene_is_valid():
    load_scene(FULL)
    assert len(NUMERIC) > 35


@pytest.mark.parametrize("bad", [True, False, "1", "0.9", "300", "", None])
@pytest.mark.parametrize("path", NUMERIC, ids=_loc)
def test_booleans_and_strings_are_never_numbers(path, bad):
    if bad is None:
        if path[-1] in ("dt_max", "phi_target", "phi_start", "wall_s", "series_dt",
                        "series_dt_star", "t", "steps", "relaxed", "n_below", "t_star",
                        "rate"):
            return  # these accept null (no value / default)
    with pytest.raises(SceneError) as exc:
        load_scene(_with(path, bad))
    locs = [loc for loc, _ in exc.value.errors]
    assert any(loc == _loc(path) or loc.startswith(_loc(path)) for loc in locs), locs


@pytest.mark.parametrize("data,field", [
    ({"n": True}, "n"), ({"n": "300"}, "n"), ({"phi": "0.9"}, "phi"), ({"seed": "1"}, "seed"),
    ({"dim": True}, "dim"), ({"probes": {"gstar": {"at_t_star": [True]}}},
                             "probes.gstar.at_t_star[0]"),
    ({"initial": {"box": [1, True], "positions": [[0.5, 0.5]], "radii": [0.1]}},
     "initial.box[1]"),
])
def test_the_reported_cases_name_their_field(data, field):
    with pytest.raises(SceneError) as exc:
        load_scene(data)
    assert field in [loc for loc, _ in exc.value.errors]


def test_json_integers_for_numbers_and_integral_numbers_for_integers():
    sc = load_scene('{"n": 300.0, "seed": 1e3, "phi": 1e-1, "radius": {"mean": 1, "cv": 0}, '
                    '"output": {"snapshots": 2.0}}')
    assert (sc.n, sc.seed, sc.output.snapshots) == (300, 1000, 2)
    assert isinstance(sc.n, int) and isinstance(sc.radius.mean, float)
    with pytest.raises(SceneError, match="n"):
        load_scene({"n": 300.5})
    # numbers from numpy (scenes built in Python) are numbers
    assert load_scene({"n": np.int64(20), "phi": np.float64(0.8)}).n == 20


def test_cli_refuses_a_boolean_n_with_exit_2(tmp_path, capsys):
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"n": True, "stages": []}))
    assert main(["run", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "invalid scene: n:" in capsys.readouterr().err


@pytest.mark.parametrize("data,field", [
    ({"integrator": {"method": "euler", "dt": 5e-324}}, "integrator.dt"),
    ({"integrator": {"method": "euler", "dt": 1e-320}}, "integrator.dt"),
    ({"integrator": {"tol": 1e-300}}, "integrator.tol"),
    ({"integrator": {"tol": 1e-15}}, "integrator.tol"),
    ({"integrator": {"dt_min": 5e-324}}, "integrator.dt_min"),
    ({"integrator": {"dt_initial": 1e-300}}, "integrator.dt_initial"),
    ({"integrator": {"skin": 1e-300}}, "integrator.skin"),
    ({"physics": {"epsilon": 1e-300}}, "physics.epsilon"),
    ({"physics": {"mu0": 5e-324}}, "physics.mu0"),
    ({"radius": {"mean": 5e-324}}, "radius.mean"),
    ({"phi": 5e-324}, "phi"),
    ({"output": {"series_dt": 5e-324}}, "output.series_dt"),
    ({"stages": [{"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-300}}}]},
     "stages[0].until.relaxed.rtol"),
    ({"probes": {"gstar": {"at_t_star": [1], "omega": {"min": 5e-324}}}},
     "probes.gstar.omega.min"),
    ({"probes": {"gstar": {"at_t_star": [1], "relax_ftol": 1e-300}}},
     "probes.gstar.relax_ftol"),
    ({"stages": [{"effects": ["elastic", "compress"], "compress": {"rate": 5e-324}}]},
     "stages[0].compress.rate"),
    ({"stages": [{"effects": ["elastic", "shear"], "shear": {"gamma0": 1e308, "omega": 1},
                  "until": {"t": 1}}]}, "stages[0].shear.gamma0"),
    ({"limits": {"wall_s": 0}}, "limits.wall_s"),
    ({"initial": {"box": [1, 1], "positions": [[1e308, 0.5]], "radii": [0.1]}}, "initial"),
])
def test_meaningless_extremes_are_refused(data, field):
    with pytest.raises(SceneError) as exc:
        load_scene(data)
    locs = [loc for loc, _ in exc.value.errors]
    assert any(loc == field or loc.startswith(field) for loc in locs), locs


def test_a_stage_without_gas_that_stops_only_on_t_star_is_refused():
    with pytest.raises(SceneError) as exc:
        load_scene({"stages": [{"effects": ["elastic"], "until": {"relaxed": {}}},
                               {"effects": ["elastic"], "until": {"t_star": 5}}]})
    assert [loc for loc, _ in exc.value.errors] == ["stages[1].until.t_star"]
    # still allowed: with gas exchange, or with another stop condition
    load_scene({"stages": [{"effects": ["elastic", "gas_film"], "until": {"t_star": 5}}]})
    load_scene({"stages": [{"effects": ["elastic"], "until": {"t_star": 5, "steps": 3}}]})


def _schema_properties(schema):
    defs = schema.get("$defs", {})
    out, seen = [], set()

    def refs(prop):
        found = [prop["$ref"]] if "$ref" in prop else []
        for key in ("anyOf", "allOf", "oneOf"):
            for alt in prop.get(key, []):
                found += refs(alt)
        if isinstance(prop.get("items"), dict):
            found += refs(prop["items"])
        return [r.split("/")[-1] for r in found]

    def walk(node, path):
        for name, prop in node.get("properties", {}).items():
            out.append((f"{path}.{name}" if path else name, prop))
            for ref in refs(prop):
                if ref not in seen:
                    seen.add(ref)
                    walk(defs[ref], f"{path}.{name}" if path else name)

    walk(schema, "")
    return out


def test_every_schema_property_has_a_description():
    props = _schema_properties(scene_schema())
    assert len(props) >= 60
    names = {p for p, _ in props}
    assert {"n", "phi", "dim", "stages", "limits.wall_s", "stages.compress.rate"} <= names
    missing = [p for p, prop in props if not str(prop.get("description", "")).strip()]
    assert not missing, missing


def test_numeric_descriptions_give_a_unit_or_say_dimensionless():
    units = ("box units", "mechanical time", "<R_in>", "F0", "t*", "bubbles", "steps",
             "dimensionless", "seconds", "1/mechanical time", "force/", "seed", "2 or 3",
             "bins", "frequencies", "number of", "(2 to", "K_b/K")
    props = _schema_properties(scene_schema())
    for path, prop in props:
        kinds = {prop.get("type")} | {a.get("type") for a in prop.get("anyOf", [])}
        if kinds & {"number", "integer"}:
            assert any(u in prop["description"] for u in units), (path, prop["description"])


# -- runs that cannot go on end cleanly --------------------------------------------------

def _tiny(**over):
    sc = {"n": 40, "phi": 0.9, "seed": 2, "physics": {"epsilon": 0.01},
          "integrator": {"method": "euler", "dt": 0.1},
          "stages": [{"effects": ["elastic"], "until": {"steps": 20}}],
          "output": {"snapshots": 2}}
    sc.update(over)
    return sc


@pytest.mark.parametrize("dt,mu0", [(1e308, 1.0), (1e300, 1e-12)])
def test_a_huge_euler_step_stops_as_unstable_naming_the_step(dt, mu0):
    # 1e308: the clock overflows; 1e300 with a tiny drag: the positions would
    res = run(_tiny(integrator={"method": "euler", "dt": dt},
                    physics={"epsilon": 0.01, "mu0": mu0}))
    s = res.summary
    assert s["stop_reason"] == "unstable" and s["ok"] is False
    assert "step" in s["message"] and "too large" in s["message"]
    assert np.isfinite(res.series["t"]).all() and np.isfinite(res.series["energy"]).all()
    for snap in res.snapshots:
        assert np.isfinite(snap["positions"]).all()


@pytest.mark.parametrize("dt", [1e3, 1e200])
def test_an_euler_step_that_empties_a_bubble_stops_before_writing_it(dt):
    sc = _tiny(integrator={"method": "euler", "dt": dt},
               stages=[{"effects": ["gas_film"], "until": {"steps": 20}}])
    res = run(sc)
    s = res.summary
    assert s["stop_reason"] == "unstable" and s["ok"] is False
    assert "gas volume negative" in s["message"] and f"dt={dt:g}" in s["message"]
    assert s["integrator"]["accepted"] == 0
    assert np.array_equal(res.snapshots[-1]["radii"], res.snapshots[0]["radii"])


def test_non_finite_positions_never_reach_the_cell_list():
    x = np.array([[0.1, 0.1], [np.nan, 0.2], [0.3, np.inf]])
    rad = np.full(3, 0.05)
    with pytest.raises(NonFiniteState) as exc:
        PairList(0.01).build(x, rad, np.array([1.0, 1.0]), 0.0)
    assert isinstance(exc.value, IntegrationStopped) and exc.value.stop_reason == "unstable"
    with pytest.raises(NonFiniteState):
        PairList(0.01).build(np.zeros((3, 2)), rad, np.array([1.0, np.nan]), 0.0)
    # the kernel itself clamps any fractional coordinate (NaN, negative, >= 1) into range
    s = np.array([[np.nan, 0.5], [-3.0, 7.0], [1.0, -np.inf], [0.999, 0.0]])
    ncell = np.array([4, 5, 1], np.int64)
    cell_of, start, order = _build_cells(s, ncell)
    assert ((cell_of >= 0) & (cell_of < 20)).all() and start[-1] == 4
    assert sorted(order) == [0, 1, 2, 3]


def test_wall_time_limit_stops_with_a_checkpoint_that_resumes():
    sc = _tiny(stages=[{"effects": ["elastic"], "until": {"t": 1e300}}],
               limits={"wall_s": 0.3})
    frames = list(stream(sc, chunk_seconds=0.05))
    kinds = [f.kind for f in frames]
    done = frames[-1].data
    assert done["stop_reason"] == "time_limit" and done["ok"] is True
    assert "limits.wall_s" in done["message"]
    assert "checkpoint" in kinds and kinds.index("checkpoint") < kinds.index("done")
    blob = [f for f in frames if f.kind == "checkpoint"][-1].data["blob"]
    steps = done["integrator"]["accepted"]
    resumed = list(stream(sc, resume=blob, chunk_seconds=0.05))
    again = resumed[-1].data
    assert again["resumed"] and again["stop_reason"] == "time_limit"
    assert again["integrator"]["accepted"] > steps


def test_no_limit_by_default():
    assert load_scene({}).limits.wall_s is None


def test_long_gstar_probes_emit_progress_frames():
    sc = {"n": 300, "phi": 0.9, "seed": 1, "physics": {"epsilon": 0.01},
          "integrator": {"method": "pc2", "tol": 1e-5},
          "stages": [{"effects": ["elastic", "gas_film"], "until": {"steps": 2}}],
          "probes": {"gstar": {"at_t_star": [0.0] * 4,
                               "omega": {"min": 1e-4, "max": 10, "points": 200}}},
          "output": {"snapshots": 0}}
    frames = list(Simulation(load_scene(sc)).frames(chunk_seconds=0.005))
    kinds = [f.kind for f in frames]
    first, last = kinds.index("gstar"), len(kinds) - 1 - kinds[::-1].index("gstar")
    during = [f for f in frames[:last] if f.kind == "progress" and "probe_t_star" in f.data]
    assert kinds.count("gstar") == 4 and len(during) >= 4
    # before the first spectrum too: the first probe itself is not silent
    assert any(f.kind == "progress" for f in frames[:first])


def _bounds(prop):
    """The numeric bounds a schema property carries, in itself, its alternatives or items."""
    found = {}
    for node in [prop, *prop.get("anyOf", []),
                 *([prop["items"]] if isinstance(prop.get("items"), dict) else [])]:
        for key in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum",
                    "ge", "gt", "le", "lt"):
            if key in node:
                found[key] = node[key]
    return found


def test_schema_bounds_use_json_schema_keywords_and_match_the_validation():
    """Every bound is written as JSON Schema writes it (minimum, exclusiveMinimum, ...), so a
    standard validator and the dashboard's builder enforce it, not as pydantic's constraint
    names; and the bounds published for optional and list fields are the ones load_scene
    enforces."""
    props = dict(_schema_properties(scene_schema()))
    raw = {p: b for p, prop in props.items()
           if (b := _bounds(prop)) and set(b) & {"ge", "gt", "le", "lt"}}
    assert not raw, raw

    def setter(path):
        def put(sc, v):
            node = sc
            keys = path.split(".")
            for k in keys[:-1]:
                node = node["stages"][0] if k == "stages" else node.setdefault(k, {})
            node[keys[-1]] = v
        return put

    cases = {"integrator.dt": "minimum", "output.series_dt": "minimum",
             "output.series_dt_star": "minimum", "stages.until.t": "exclusiveMinimum",
             "stages.until.steps": "minimum", "limits.wall_s": "exclusiveMinimum",
             "probes.gstar.at_t_star": "minimum"}
    for path, key in cases.items():
        bound = _bounds(props[path])[key]
        bad = bound if key.startswith("exclusive") else bound - 1
        if path.endswith("at_t_star"):
            bad = [bad]
        sc = json.loads(json.dumps(FULL))
        sc.setdefault("limits", {})
        setter(path)(sc, bad)
        with pytest.raises(SceneError) as info:
            load_scene(sc)
        locs = [loc for loc, _ in info.value.errors]
        want = path.replace("stages.", "stages[0].")
        assert any(loc.startswith(want) for loc in locs), (path, locs)


def test_a_bound_of_many_digits_is_written_compactly():
    with pytest.raises(SceneError) as info:
        load_scene({**FULL, "phi": -0.1})
    assert info.value.errors == [("phi", "Input should be greater than or equal to 1e-12")]
    with pytest.raises(SceneError) as info:
        load_scene({**FULL, "physics": {**FULL["physics"], "mu0": 1e15}})
    assert info.value.errors == [("physics.mu0", "Input should be less than or equal to 1e+12")]
