"""Validation errors are capped (the first few and a count of the rest) wherever they are
listed, and a bad scene cannot make the web process use many times its size."""

from __future__ import annotations

import asyncio
import concurrent.futures
import subprocess
import sys
import textwrap

import pytest

from tests.support.lab import small_scene

N_BAD = 20_000
MAX_ERRORS = 50  # foamlab.service.validation.MAX_ERRORS


def bad_initial(n: int = N_BAD, what: str = "positions") -> dict:
    s = small_scene()
    del s["n"]
    pos, radii = [[0.5, 0.5]] * n, [0.001] * n
    if what == "positions":
        pos = [[-1, "x"]] * n
    else:
        radii = [-1.0] * n
    s["initial"] = {"box": [1.0, 1.0], "positions": pos, "radii": radii}
    return s


def check_capped(r, total: int, prefix: str = "") -> list[dict]:
    assert r.status_code == 422, r.text[:300]
    assert len(r.content) < 16_000, len(r.content)
    detail = r.json()["detail"]
    assert len(detail) == MAX_ERRORS + 1
    assert all(set(d) == {"field", "msg"} for d in detail)
    more = detail[-1]
    assert more["field"] == "(more)"
    assert more["msg"] == f"{total - MAX_ERRORS} more errors not listed ({total} in all)"
    assert all(d["field"].startswith(prefix) for d in detail[:-1]), detail[:3]
    return detail


@pytest.mark.parametrize("what", ["positions", "radii"])
def test_many_bad_entries_give_a_short_list_and_the_count(client, what):
    r = client.post("/api/jobs", json=bad_initial(what=what))
    detail = check_capped(r, N_BAD, f"initial.{what}[")
    assert detail[0]["field"] == f"initial.{what}[0]" and detail[49]["field"].endswith("[49]")
    assert client.get("/api/jobs").json()["count"] == 0


def test_many_errors_from_the_full_validator_are_capped(client):
    s = small_scene()
    s["physics"] = {**s.get("physics", {}), **{f"unknown_{i}": 1 for i in range(3000)}}
    detail = check_capped(client.post("/api/jobs", json=s), 3000, "physics.")
    assert "unknown_" in detail[0]["field"]


def test_a_few_bad_entries_are_all_named(client):
    s = bad_initial(n=300)
    s["initial"]["positions"] = [[0.5, 0.5]] * 297 + [[0.1, "x"], [0.2], [0.3, None]]
    r = client.post("/api/jobs", json=s)
    assert r.status_code == 422
    fields = [d["field"] for d in r.json()["detail"]]
    assert "(more)" not in fields and any(f.startswith("initial.positions[297]") for f in fields)


def test_overlong_lists_are_refused_before_validation(client):
    s = small_scene()
    s["probes"] = {"gstar": {"at_t_star": ["x"] * 50_000}}
    r = client.post("/api/jobs", json=s)
    assert r.status_code == 422 and len(r.content) < 4000
    d = r.json()["detail"]
    assert d[0]["field"] == "probes.gstar.at_t_star" and "50000 entries" in d[0]["msg"]


def test_study_errors_are_capped_and_counted(client):
    body = {"scene": bad_initial(), "tols": [2.0], "dts": [0.1]}
    r = client.post("/api/accuracy", json=body)
    detail = check_capped(r, N_BAD + 1)
    assert detail[0]["field"] == "tols[0]"
    assert detail[1]["field"] == "scene.initial.positions[0]"


def test_bad_scene_memory_stays_near_its_size():
    """Parse and validate a ~2 MB scene with 100k bad positions in a fresh process: the
    peak stays within a few times the body (the full validator alone took ~90x)."""
    code = textwrap.dedent("""
        import json, resource, sys
        from tests.service.unit.test_error_caps import bad_initial
        from foamlab.service.api.body import BadBody, parse_json_body, scene_from
        body = json.dumps(bad_initial(100_000)).encode()
        rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        base = rss()
        try:
            scene_from(parse_json_body(body, "application/json", 64), 10**6)
        except BadBody as exc:
            print(len(body), rss() - base, len(exc.detail))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    size, grown, listed = map(int, out)
    assert size > 1_500_000 and listed == MAX_ERRORS + 1
    assert grown < 15 * size, (size, grown)


def test_parse_budget_lets_one_large_body_at_a_time():
    from foamlab.service.api.body import ParseBudget

    async def run():
        budget, order = ParseBudget(1000, small=10), []

        async def one(name, size, pause):
            async with budget.hold(size):
                order.append(f"{name}+")
                await asyncio.sleep(pause)
                order.append(f"{name}-")

        await asyncio.gather(one("a", 800, 0.05), one("b", 900, 0.0), one("tiny", 5, 0.0))
        return order, budget.used

    # in a thread of its own: a sync Playwright in the same test session keeps a loop running
    # on the main thread, where asyncio.run() refuses to start
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        order, used = pool.submit(asyncio.run, run()).result(30)
    assert used == 0
    assert order.index("a-") < order.index("b+")  # b waited for a
    assert order.index("tiny+") < order.index("a-")  # small bodies do not wait
