"""SSE: resume with Last-Event-ID without loss or duplicates; many followers at once."""

from __future__ import annotations

import asyncio
import concurrent.futures
import statistics
import time

import httpx

from tests.support.lab import follow, parse_sse, small_scene


def test_resume_with_last_event_id_equals_full_replay(http):
    jid = http.post("/api/jobs", json=small_scene(seed=5)).json()["id"]
    first = follow(http, jid, stop_after=7)  # disconnect part-way, while it runs
    assert len(first) == 7
    rest = follow(http, jid, last_id=first[-1][0])
    assert rest[-1][1] == "done"
    full = follow(http, jid)  # the job has ended: a full replay from the log
    assert first + rest == full
    assert len({e[0] for e in full}) == len(full)
    # resuming from the last event's id gives an empty, ended stream
    assert follow(http, jid, last_id=full[-1][0]) == []
    # query-parameter form for clients that cannot set the header
    with http.stream("GET", f"/api/jobs/{jid}/events", params={"after": full[-5][0]}) as r:
        tail = list(parse_sse(r.iter_lines()))
    assert tail == full[-4:]


async def _follow_async(client: httpx.AsyncClient, jid: str) -> list[tuple]:
    lines = []
    async with client.stream("GET", f"/api/jobs/{jid}/events") as r:
        assert r.status_code == 200
        async for line in r.aiter_lines():
            lines.append(line)
    return list(parse_sse(lines))


def test_twenty_followers_while_jobs_run_and_api_stays_fast(lab, http):
    jids = [http.post("/api/jobs", json=small_scene(n=220, n_below=80, seed=s)).json()["id"]
            for s in (11, 12)]

    async def main():
        limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)
        async with httpx.AsyncClient(base_url=lab.url, timeout=120, limits=limits) as c:
            followers = [asyncio.create_task(_follow_async(c, jids[k % 2])) for k in range(20)]
            latencies = []
            async with httpx.AsyncClient(base_url=lab.url, timeout=30) as probe:
                while not all(f.done() for f in followers):
                    t0 = time.perf_counter()
                    r = await probe.get(f"/api/jobs/{jids[0]}")
                    latencies.append(time.perf_counter() - t0)
                    assert r.status_code == 200
                    await asyncio.sleep(0.02)
                    assert len(latencies) < 20000
            return await asyncio.gather(*followers), latencies

    # a fresh thread owns its event loop: a sync Playwright left running by the browser tests
    # keeps a loop on the main thread, where asyncio.run() would refuse to start
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        results, latencies = pool.submit(asyncio.run, asyncio.wait_for(main(), 180)).result()
    for k, events in enumerate(results):
        assert events[-1][1] == "done"
        assert events == follow(http, jids[k % 2])  # every follower saw the whole log
    latencies.sort()
    p99 = latencies[int(0.99 * (len(latencies) - 1))]
    print(f"\nGET /api/jobs/{{id}} with 20 streams: n={len(latencies)} "
          f"median={1e3 * statistics.median(latencies):.1f} ms p99={1e3 * p99:.1f} ms")
    assert len(latencies) >= 20
    # a request that waited behind the streams (a blocked event loop, a follower holding the
    # store) would take of the order of the jobs' run time, seconds. The bounds are wide: the
    # followers' own parsing shares the two cores with the workers and the web process, and a
    # 2.0 GHz CI host measured p99 = 300-320 ms (median 30-45 ms), the slow requests spread
    # over the whole run. The speed itself is a benchmark's figure (docs/benchmarks.md)
    assert statistics.median(latencies) < 0.25
    assert p99 < 1.0
