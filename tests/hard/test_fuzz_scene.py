"""Fuzz the scene schema through the CLI: no scene can crash the process or run without end.

A seeded generator sets every numeric field of the JSON Schema (found by walking it, so a new
field is fuzzed too) to extremes one at a time — 0, a subnormal 5e-324, tiny, huge 1e308,
negative, integral and fractional — in a small base scene that lists every block (compress,
shear, gas exchange, all stop conditions, a G* probe, a radius PDF). Each scene goes through
``foamlab run``: the exit code must be 0 (ran), 1 (the run stopped on a failure, e.g.
"unstable") or 2 (refused, naming the field) — never a signal, a Python exception escaping
the CLI, or a hang. The cases run in one subprocess per batch (start-up costs seconds);
a few run as separate ``python -m foamlab.cli`` processes, exactly as a user would.
"""

from __future__ import annotations

import copy
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

from foamlab.scene import load_scene, scene_schema

BACKEND = str(Path(__file__).resolve().parents[2] / "backend")
DRIVER = str(Path(__file__).with_name("_fuzz_driver.py"))

EXTREMES = [0, 5e-324, 1e-300, 1e-12, 1e308, -1, -1e308, 0.5, 3, 2**63, 10**18]


def base_scene() -> dict:
    """Small (8 bubbles, a few steps per stage) but with every block present."""
    return {
        "name": "fuzz", "seed": 3, "dim": 2, "n": 8, "phi": 0.9,
        "radius": {"mean": 0.006, "cv": 0.2},
        "physics": {"epsilon": 0.01, "r_min": 0.1, "mu0": 1.0, "sigma0": 1.0,
                    "gas_bulk_ratio": 0.1},
        "integrator": {"method": "pc2", "tol": 1e-5, "dt_initial": 1e-2, "dt_min": 1e-10,
                       "dt_max": 1e6, "skin": 0.5,
                       "quasistatic": {"ftol": 1e-8, "tol": 1e-5, "dt_star_initial": 1e-3,
                                       "dt_star_min": 1e-10, "dt_star_max": 0.1, "jump": 0.2,
                                       "avalanche_steps": 1000, "dt_star_event": 1e-4,
                                       "newton_steps": 8, "max_relax_steps": 10000,
                                       "flow_step": 0.05, "flow_chunk": 50,
                                       "polish_force": 1e-3, "local_hops": 0}},
        "stages": [
            {"effects": ["elastic", "compress"],
             "compress": {"phi_start": 0.5, "phi_target": 0.9, "rate": 1.0},
             "until": {"steps": 15}},
            {"effects": ["elastic", "shear"], "shear": {"gamma0": 0.01, "omega": 0.1},
             "until": {"t": 5.0, "steps": 10, "relaxed": {"rtol": 1e-5, "window": 5}}},
            {"effects": ["elastic", "shear"], "shear": {"rate": 1e-3},
             "until": {"t": 5.0, "steps": 10}},
            {"effects": ["elastic", "gas_film", "gas_bulk"],
             "until": {"t_star": 1.0, "n_below": 2, "steps": 15},
             "integrator": {"method": "quasistatic"}},
        ],
        "probes": {"gstar": {"at_t_star": [0, 0.01], "damping": "contact",
                             "omega": {"min": 1e-3, "max": 1.0, "points": 8},
                             "relax": True, "relax_ftol": 1e-8, "max_pushes": 2}},
        "output": {"series_dt_star": 0.01, "series_dt": 0.5, "snapshots": 3,
                   "radius_pdf": {"bins": 10}},
        "limits": {"wall_s": 20.0},
        "resources": {"threads": 1},
    }


def initial_scene() -> dict:
    s = base_scene()
    s.pop("n"), s.pop("phi"), s.pop("radius")
    s["stages"] = [s["stages"][1], s["stages"][3]]
    s["initial"] = {"box": [0.05, 0.05],
                    "positions": [[0.01, 0.01], [0.03, 0.012], [0.02, 0.035], [0.04, 0.04]],
                    "radii": [0.008, 0.009, 0.007, 0.0085]}
    return s


def euler_scene() -> dict:
    s = base_scene()
    s["integrator"] = {"method": "euler", "dt": 0.1, "skin": 0.5}
    s["stages"] = s["stages"][2:]
    del s["stages"][-1]["integrator"]  # euler in the gas stage too
    return s


BASES = (base_scene, initial_scene, euler_scene)


def numeric_paths(scene: dict, prefix=()) -> list[tuple]:
    """Every path to a number (not a bool) in ``scene``; of a list of numbers, the first."""
    out = []
    items = scene.items() if isinstance(scene, dict) else enumerate(scene)
    if isinstance(scene, list) and scene and not isinstance(scene[0], dict | list):
        items = [(0, scene[0])]
    for key, v in items:
        path = (*prefix, key)
        if isinstance(v, bool):
            continue
        if isinstance(v, int | float):
            out.append(path)
        elif isinstance(v, dict | list):
            out.extend(numeric_paths(v, path))
    return out


def schema_numeric_fields() -> set[str]:
    """Names of the schema's number/integer properties (to check the base covers them)."""
    schema = scene_schema()
    defs = schema.get("$defs", {})
    names = set()

    def types(prop):
        t = {prop.get("type")}
        for alt in prop.get("anyOf", []):
            t |= types(alt)
        if "items" in prop:
            t |= types(prop["items"])
        return t

    def walk(node, path, seen):
        for name, prop in node.get("properties", {}).items():
            if types(prop) & {"number", "integer"}:
                names.add(f"{path}.{name}" if path else name)
            refs = [prop.get("$ref")] + [a.get("$ref") for a in prop.get("anyOf", [])]
            refs += [prop.get("items", {}).get("$ref")]
            for ref in filter(None, refs):
                key = ref.split("/")[-1]
                if key not in seen:
                    walk(defs[key], f"{path}.{name}" if path else name, seen | {key})

    walk(schema, "", set())
    return names


def _name(path) -> str:
    return ".".join(str(p) for p in path if not isinstance(p, int))


def _set(scene, path, value):
    node = scene
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def fuzz_cases(seed: int = 20240611) -> list[dict]:
    rng = random.Random(seed)
    cases = []
    for make in BASES:
        base = make()
        for path in numeric_paths(base):
            for value in EXTREMES:
                sc = copy.deepcopy(base)
                _set(sc, path, value)
                cases.append(sc)
    # a few with two fields at extremes at once, the euler step included
    paths = numeric_paths(base_scene())
    for _ in range(40):
        sc = base_scene()
        if rng.random() < 0.5:
            sc["integrator"] = {"method": "euler", "dt": rng.choice([1e-12, 0.1, 1e6, 1e308])}
            paths_here = numeric_paths(sc)
        else:
            paths_here = paths
        for path in rng.sample(paths_here, 2):
            _set(sc, path, rng.choice(EXTREMES))
        cases.append(sc)
    return cases


def test_base_scenes_are_valid_and_cover_every_numeric_field():
    for make in BASES:
        load_scene(make())
    covered = {_name(p) for make in BASES for p in numeric_paths(make())}
    missing = schema_numeric_fields() - covered
    assert not missing, f"the fuzz base scenes do not set {sorted(missing)}"


def _run_batch(cases, tmp_path, timeout):
    (tmp_path / "cases.json").write_text(json.dumps(cases))
    proc = subprocess.run(
        [sys.executable, DRIVER, BACKEND, str(tmp_path / "cases.json"), str(tmp_path)],
        capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (
        f"the CLI process died (returncode {proc.returncode}: a signal if negative) after "
        f"{proc.stdout.count(chr(10))} cases; stderr tail: {proc.stderr[-1500:]}")
    results = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(results) == len(cases)
    return results


@pytest.mark.parametrize("part", [0, 1])
def test_fuzzed_scenes_never_crash_or_hang(part, tmp_path):
    cases = fuzz_cases()
    half = cases[part::2]
    results = _run_batch(half, tmp_path, timeout=240)
    crashes = [(r["case"], r["error"]) for r in results if "error" in r]
    assert not crashes, "an exception escaped the CLI:\n" + "\n".join(
        f"case {k}: {json.dumps(half[k])[:400]}\n{tb}" for k, tb in crashes[:3])
    bad = [r for r in results if r["rc"] not in (0, 1, 2)]
    assert not bad, bad
    codes = {r["rc"] for r in results}
    assert {0, 2} <= codes  # the generator does reach both valid and refused scenes


@pytest.mark.parametrize("integrator,code", [
    ({"method": "euler", "dt": 1e308}, 1),
    ({"method": "euler", "dt": 5e-324}, 2),
    ({"method": "pc2", "tol": 1e-300}, 2),
])
def test_cli_process_exits_cleanly(integrator, code, tmp_path):
    sc = base_scene()
    sc["n"] = 50  # a box wide enough for the bubbles (8 would stop as bubble_too_large)
    sc["integrator"] = integrator
    sc["stages"] = [{"effects": ["elastic"], "until": {"steps": 5}}]
    f = tmp_path / "s.json"
    f.write_text(json.dumps(sc))
    proc = subprocess.run([sys.executable, "-m", "foamlab.cli", "run", str(f), "--out",
                           str(tmp_path / "out"), "--quiet"], capture_output=True, text=True,
                          timeout=120, env={"PYTHONPATH": BACKEND, "PATH": ""})
    assert proc.returncode == code, proc.stderr[-1500:]
    if code == 1:
        summary = json.loads((tmp_path / "out" / "summary.json").read_text())
        assert summary["stop_reason"] == "unstable" and summary["ok"] is False
        assert "step" in summary["message"] and "too large" in summary["message"]
    else:
        assert "integrator." in proc.stderr
