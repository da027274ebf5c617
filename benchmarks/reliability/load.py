"""Status polls and event streams against a live stack while jobs train.

    python -m benchmarks.reliability.load --seconds 30            # closed loop
    python -m benchmarks.reliability.load --rate 200 --seconds 60 --workers 2   # open loop: docs/reliability.md
    python -m benchmarks.reliability.load --seconds 5 --pollers 4 # what CI runs

Starts Redis (AOF), ``--workers`` rq workers and the API (uvicorn, its own
process) on loopback, submits ``--jobs`` jobs that train for the whole run,
then for ``--seconds``:

* ``--pollers`` clients each GET ``/v1/jobs/{id}`` in a closed loop (the next
  request as soon as the last answered), over all jobs in turn; or, with
  ``--rate``, an open loop: one GET every 1/rate seconds whatever the answers
  do, each timed from when it was due to be sent, so a server that falls
  behind shows as latency instead of as fewer requests;
* ``--streams`` clients each hold a training job's ``/v1/jobs/{id}/events``
  open and read it, reconnecting with ``Last-Event-ID`` every ``--hold``
  seconds as a browser would.

Prints one JSON object: requests/s, p50/p99 latency and errors of the polls;
streams opened, events read, time to first event and errors of the streams;
and the training iterations the jobs made meanwhile (the load must not stall
them). Everything shares this machine's cores, so the figures are a floor.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
import time
from pathlib import Path

import httpx

KEY = {"X-API-Key": "test-key"}


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return round(1000 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 2)


async def _poller(base: str, ids: list[str], until: float, out: dict) -> None:
    async with httpx.AsyncClient(base_url=base, headers=KEY, timeout=30) as client:
        n = 0
        while time.monotonic() < until:
            job_id = ids[n % len(ids)]
            n += 1
            started = time.perf_counter()
            try:
                r = await client.get(f"/v1/jobs/{job_id}")
                ok = r.status_code == 200 and r.json()["id"] == job_id
            except (httpx.HTTPError, ValueError) as exc:
                ok = False
                out["error_kinds"].append(type(exc).__name__)
            out["latencies"].append(time.perf_counter() - started)
            if not ok:
                out["errors"] += 1


async def _open_loop(base: str, ids: list[str], until: float, out: dict, rate: float, connections: int = 32) -> None:
    """One GET every 1/rate s; latency counts from the request's due time.

    Raw keep-alive HTTP/1.1 on ``connections`` sockets, not httpx: the client shares
    the cores with the API and the training, and httpx's own CPU per request would
    be most of what is measured."""
    host, port = base.removeprefix("http://").split(":")
    due: asyncio.Queue[tuple[str, float] | None] = asyncio.Queue()
    head = "\r\n".join([f"Host: {host}:{port}", f"X-API-Key: {KEY['X-API-Key']}", "Connection: keep-alive"])

    async def connection() -> None:
        reader, writer = await asyncio.open_connection(host, int(port))
        while (item := await due.get()) is not None:
            job_id, at = item
            try:
                writer.write(f"GET /v1/jobs/{job_id} HTTP/1.1\r\n{head}\r\n\r\n".encode())
                status = (await reader.readline()).split(b" ")[1]
                length = 0
                while (line := await reader.readline()) not in (b"\r\n", b""):
                    if line.lower().startswith(b"content-length:"):
                        length = int(line.split(b":")[1])
                body = await reader.readexactly(length)
                ok = status == b"200" and job_id.encode() in body
            except (OSError, IndexError, ValueError, asyncio.IncompleteReadError) as exc:
                ok = False
                out["error_kinds"].append(type(exc).__name__)
                writer.close()
                reader, writer = await asyncio.open_connection(host, int(port))
            out["latencies"].append(time.perf_counter() - at)
            out["due"].append(at - start)
            if not ok:
                out["errors"] += 1
        writer.close()

    start, n = time.perf_counter(), 0
    workers = [asyncio.create_task(connection()) for _ in range(connections)]
    while time.monotonic() < until:
        at = start + n / rate
        await asyncio.sleep(max(0.0, at - time.perf_counter()))
        due.put_nowait((ids[n % len(ids)], at))
        n += 1
    out["late_sends"] = n - round((time.perf_counter() - start) * rate)
    for _ in workers:
        due.put_nowait(None)
    await asyncio.gather(*workers)


async def _stream(base: str, ids: list[str], until: float, out: dict, n: int, hold: float) -> None:
    async with httpx.AsyncClient(base_url=base, headers=KEY, timeout=httpx.Timeout(30, read=30)) as client:
        last_id: dict[str, str] = {}
        while time.monotonic() < until:
            job_id = ids[n % len(ids)]
            n += 1
            headers = {"Last-Event-ID": last_id[job_id]} if job_id in last_id else {}
            started = time.perf_counter()
            first = True
            try:
                # held for ``hold`` seconds, then dropped: a tab closing, or a browser reconnecting
                async with asyncio.timeout(max(0.1, min(until, time.monotonic() + hold) - time.monotonic())):
                    async with client.stream("GET", f"/v1/jobs/{job_id}/events", headers=headers) as r:
                        if r.status_code != 200:
                            out["errors"] += 1
                            continue
                        out["opened"] += 1
                        async for line in r.aiter_lines():
                            if line.startswith("id:"):
                                last_id[job_id] = line[3:].strip()
                            if line.startswith("event:"):
                                out["events"] += 1
                                if first:
                                    out["first_event"].append(time.perf_counter() - started)
                                    first = False
                                if line.endswith("end"):
                                    break
            except TimeoutError:
                continue
            except httpx.HTTPError as exc:
                out["errors"] += 1
                out["error_kinds"].append(type(exc).__name__)


async def _drive(
    base: str,
    ids: list[str],
    running: list[str],
    seconds: float,
    pollers: int,
    streams: int,
    hold: float,
    rate: float | None = None,
) -> dict:
    until = time.monotonic() + seconds
    polls: dict = {"latencies": [], "due": [], "errors": 0, "error_kinds": []}
    events = {"opened": 0, "events": 0, "first_event": [], "errors": 0, "error_kinds": []}
    started = time.monotonic()
    if rate:
        polling = [_open_loop(base, ids, until, polls, rate)]
    else:
        polling = [_poller(base, ids, until, polls) for _ in range(pollers)]
    await asyncio.gather(*polling, *(_stream(base, running, until, events, i, hold) for i in range(streams)))
    elapsed = time.monotonic() - started
    return {
        "polls": {
            "loop": f"open, {rate:g} requests/s" if rate else f"closed, {pollers} clients",
            "requests": len(polls["latencies"]),
            "requests_per_s": round(len(polls["latencies"]) / elapsed, 1),
            "p50_ms": _percentile(polls["latencies"], 0.50),
            "p99_ms": _percentile(polls["latencies"], 0.99),
            "max_ms": _percentile(polls["latencies"], 1.0),
            "errors": polls["errors"],
            "error_kinds": sorted(set(polls["error_kinds"])),
            **_slow_seconds(polls["due"], polls["latencies"]),
        },
        "streams": {
            "clients": streams,
            "opened": events["opened"],
            "events": events["events"],
            "first_event_p50_ms": _percentile(events["first_event"], 0.50),
            "first_event_p99_ms": _percentile(events["first_event"], 0.99),
            "errors": events["errors"],
            "error_kinds": sorted(set(events["error_kinds"])),
        },
    }


def _slow_seconds(due: list[float], latencies: list[float], over: float = 0.1) -> dict:
    """Where the tail comes from (open loop): the seconds of the run whose slowest poll
    took over ``over`` s. A stall of the API delays every poll due during it, so a
    few stalls make the p99 on their own."""
    if not due:
        return {}
    worst: dict[int, float] = {}
    for at, latency in zip(due, latencies, strict=True):
        worst[int(at)] = max(worst.get(int(at), 0.0), latency)
    slow = sorted(((s, round(1000 * v)) for s, v in worst.items() if v > over), key=lambda sv: -sv[1])
    return {f"seconds_over_{1000 * over:g}ms": len(slow), "slowest_seconds": slow[:10]}


def run(
    seconds: float, pollers: int, streams: int, workers: int, jobs: int, hold: float, rate: float | None = None
) -> dict:
    from benchmarks.reliability.stack import Stack
    from harness.jobs import TINY_JOB
    from harness.shapes import write_cube
    from harness.waiting import wait_until

    job = {**TINY_JOB, "max_iterations": "1000000", "min_iterations": "1000000", "time_budget": str(int(seconds + 30))}
    with tempfile.TemporaryDirectory(prefix="load-") as tmp, Stack(Path(tmp), workers=workers, api=True) as stack:
        scan = write_cube(Path(tmp) / "cube.ply").read_bytes()
        with stack.api.client() as c:
            ids = [c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=job).json()["id"] for _ in range(jobs)]
            for job_id in ids[:workers]:
                wait_until(
                    lambda job_id=job_id: c.get(f"/v1/jobs/{job_id}").json()["state"] == "training",
                    120,
                    what="a job per worker to train",
                )
            before = _iteration(c, ids[0])
            report = asyncio.run(_drive(stack.api.url, ids, ids[:workers], seconds, pollers, streams, hold, rate))
            report["training_iterations_during_load"] = _iteration(c, ids[0]) - before
            for job_id in ids:
                c.post(f"/v1/jobs/{job_id}/cancel")
    report.update(seconds=seconds, workers=workers, jobs=jobs, cpus=os.cpu_count())
    return report


def _iteration(client: httpx.Client, job_id: str) -> int:
    return int((client.get(f"/v1/jobs/{job_id}").json().get("progress") or {}).get("iteration") or 0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=30)
    parser.add_argument("--pollers", type=int, default=8, help="closed-loop status pollers")
    parser.add_argument("--rate", type=float, default=None, help="open loop instead: status polls per second")
    parser.add_argument("--streams", type=int, default=4, help="event-stream readers")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=3, help="jobs submitted (one trains per worker)")
    parser.add_argument("--hold", type=float, default=5.0, help="seconds a stream is held before reconnecting")
    args = parser.parse_args(argv)
    report = run(args.seconds, args.pollers, args.streams, args.workers, args.jobs, args.hold, args.rate)
    print(json.dumps(report, indent=2))
    return 1 if report["polls"]["errors"] or report["streams"]["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
