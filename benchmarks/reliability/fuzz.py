"""Fuzz the scan readers (atheris, coverage-guided) and the upload endpoint (over HTTP).

    python -m benchmarks.reliability.fuzz --seconds 300          # the long run
    python -m benchmarks.reliability.fuzz --seconds 20           # what CI runs

**readers**: libFuzzer, through atheris, mutates files and feeds them to
:func:`selfsample.io.read_scan`, with coverage of ``selfsample`` and
``plyfile`` and ``laspy`` guiding it; half the mutations are the corpus's own (a huge
declared count, a wrong type, NaN, a long line...). Anything but a cloud or a
``ScanError`` is a crash; so is an input that takes over 10 s or pushes the
process past 2 GiB (libFuzzer's ``-timeout`` and ``-rss_limit_mb``). Without
atheris installed the same harness runs on the corpus's mutations alone.

**upload**: hostile files, names and form fields POSTed to a live API (uvicorn
in its own process, a real Redis); any 5xx or dropped connection is a failure,
accepted jobs are deleted at once, and the API's resident memory is sampled.

The last line printed is a JSON summary; the exit status is non-zero if any
crash, hang, memory blow-up or 5xx was seen.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXTENSIONS = ("ply", "xyz", "txt", "csv", "pts", "las", "laz", "e57", "obj", "off")
STATS_EVERY = 1.0


# -- the readers, in a child process run by libFuzzer ------------------------------


def _child(argv: list[str]) -> None:
    """Entry point of the fuzzing process: ``python -m benchmarks.reliability.fuzz --child ...``."""
    stats_path = Path(os.environ["FUZZ_STATS"])
    scratch = Path(tempfile.mkdtemp(prefix="fuzz-", dir="/dev/shm" if Path("/dev/shm").is_dir() else None))
    stats = {"inputs": 0, "clouds": 0, "scan_errors": 0, "slowest_s": 0.0}
    slowest_path = stats_path.with_name("slowest-input")
    last_write = [0.0]
    try:
        import atheris
    except ImportError:
        atheris = None

    if atheris is not None:
        with atheris.instrument_imports(include=["selfsample", "plyfile", "laspy"]):
            from selfsample.io import ScanError, read_scan
    else:
        from selfsample.io import ScanError, read_scan
    import warnings

    from benchmarks.reliability import corpus

    warnings.simplefilter("ignore")

    def one_input(data: bytes) -> None:
        if not data:
            return
        path = scratch / f"input.{EXTENSIONS[data[0] % len(EXTENSIONS)]}"
        path.write_bytes(data[1:])
        started = time.perf_counter()
        try:
            cloud = read_scan(path, max_points=1_000_000)
            assert cloud.points.shape[1] == 3
            stats["clouds"] += 1
        except ScanError:
            stats["scan_errors"] += 1
        stats["inputs"] += 1
        took = time.perf_counter() - started
        if took > stats["slowest_s"]:
            stats["slowest_s"] = took
            slowest_path.write_bytes(data)
        now = time.monotonic()
        if now - last_write[0] > STATS_EVERY:
            last_write[0] = now
            stats_path.write_text(json.dumps(stats))

    if atheris is None:  # no coverage guidance: the corpus's mutations, for the given time
        deadline = time.monotonic() + float(os.environ["FUZZ_SECONDS"])
        rng = random.Random(int(os.environ.get("FUZZ_SEED", "0")))
        seeds = corpus.seeds()
        while time.monotonic() < deadline:
            name, data = corpus.hostile(rng, seeds)
            one_input(bytes([EXTENSIONS.index(name.rsplit(".", 1)[1])]) + data)
        stats_path.write_text(json.dumps(stats))
        return

    def mutator(data: bytes, max_size: int, seed: int) -> bytes:
        rng = random.Random(seed)
        if not data or rng.random() < 0.5:
            return atheris.Mutate(data, max_size)
        head, body = data[:1], data[1:]
        return (head + rng.choice(corpus.MUTATIONS)(body, rng))[: max(max_size, 1)]

    atheris.Setup(argv, one_input, custom_mutator=mutator)
    atheris.Fuzz()


def fuzz_readers(seconds: float, workdir: Path, seed: int, keep: Path | None = None) -> dict:
    """Run the child under libFuzzer for ``seconds``; returns its figures.

    Crash, timeout and out-of-memory inputs, and the slowest input seen, are
    copied to ``keep`` (when given): the work directory is temporary, and an
    input that failed once on a slow machine is the one thing worth having."""
    from benchmarks.reliability import corpus

    seeds_dir = workdir / "corpus"
    seeds_dir.mkdir(parents=True, exist_ok=True)
    for name, data in corpus.seeds().items():
        ext = name.rsplit(".", 1)[1]
        (seeds_dir / name).write_bytes(bytes([EXTENSIONS.index(ext)]) + data)
    stats_path = workdir / "stats.json"
    env = {
        **os.environ,
        "FUZZ_STATS": str(stats_path),
        "FUZZ_SECONDS": str(seconds),
        "FUZZ_SEED": str(seed),
        "OMP_NUM_THREADS": "1",
        "PYTHONWARNINGS": "ignore",
    }
    try:
        import atheris  # noqa: F401

        engine = "atheris"
    except ImportError:
        engine = "corpus mutations (atheris not installed)"
    args = [
        sys.executable,
        "-m",
        "benchmarks.reliability.fuzz",
        "--child",
        f"-max_total_time={int(seconds)}",
        "-timeout=10",
        "-rss_limit_mb=2048",
        f"-seed={seed}",
        "-max_len=262144",
        f"-artifact_prefix={workdir}/",
        "-print_final_stats=1",
        str(seeds_dir),
    ]
    started = time.monotonic()
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=seconds + 120)
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    runs = re.search(r"Done (\d+) runs", done.stderr)
    crashes = (
        sorted(p.name for p in workdir.glob("crash-*"))
        + sorted(p.name for p in workdir.glob("timeout-*"))
        + sorted(p.name for p in workdir.glob("oom-*"))
    )
    if done.returncode != 0:
        (workdir / "fuzz.log").write_text(done.stderr[-50_000:])
    kept = _keep(workdir, [*crashes, "slowest-input", "fuzz.log"], keep)
    report = {
        "target": "readers",
        "engine": engine,
        "seconds": round(time.monotonic() - started, 1),
        "inputs": int(runs.group(1)) if runs else stats.get("inputs", 0),
        "clouds": stats.get("clouds"),
        "scan_errors": stats.get("scan_errors"),
        "slowest_input_s": round(stats.get("slowest_s", 0.0), 3),
        "peak_rss_mb": _peak_rss(done.stderr),
        "crashes": len(crashes) + (0 if done.returncode == 0 else int(not crashes)),
        "crash_files": crashes,
        "kept_in": kept,
    }
    if done.returncode != 0:
        report["log_tail"] = done.stderr[-3000:]
    return report


def _keep(workdir: Path, names: list[str], keep: Path | None) -> str | None:
    if keep is None:
        return None
    keep.mkdir(parents=True, exist_ok=True)
    for name in names:
        if (workdir / name).exists():
            shutil.copyfile(workdir / name, keep / name)
    return str(keep)


def _peak_rss(log: str) -> int | None:
    found = re.findall(r"rss: (\d+)Mb", log)
    return max(map(int, found)) if found else None


# -- the upload endpoint, over HTTP ---------------------------------------------------


def fuzz_upload(seconds: float, workdir: Path, seed: int) -> dict:
    import httpx

    from benchmarks.reliability import corpus
    from benchmarks.reliability.stack import Stack
    from harness.jobs import TINY_JOB

    rng = random.Random(seed)
    seeds = corpus.seeds()
    fields = {k.encode(): v.encode() for k, v in TINY_JOB.items()}
    statuses: dict[int, int] = {}
    failures: list[str] = []
    peak_rss = 0
    inputs = 0
    latencies: list[float] = []
    with Stack(workdir, workers=0, api=True, max_active_jobs_per_key=0) as stack:
        rss_file = Path(f"/proc/{stack.api.proc.pid}/status")
        with stack.api.client() as client:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                seed_name, data = (
                    corpus.hostile(rng, seeds)
                    if rng.random() < 0.8
                    else (rng.choice(sorted(seeds)), seeds[rng.choice(sorted(seeds))])
                )
                name = rng.choice(corpus.HOSTILE_NAMES) if rng.random() < 0.3 else seed_name.encode()
                if rng.random() < 0.5:
                    name = corpus.with_extension(name, seed_name)
                form = dict(fields)
                if rng.random() < 0.3:
                    form[rng.choice(sorted(fields) + [b"format", b"label", b"junk"])] = rng.choice(
                        [b"nan", b"-1", b"1e999", b"\xff", b"", b"x" * 9000, rng.randbytes(20)]
                    )
                body, ctype = corpus.multipart(form, name.replace(b'"', b"'"), data)
                started = time.perf_counter()
                try:
                    r = client.post("/v1/jobs", content=body, headers={"Content-Type": ctype})
                except httpx.HTTPError as exc:
                    failures.append(f"{type(exc).__name__}: {exc}")
                    continue
                finally:
                    inputs += 1
                latencies.append(time.perf_counter() - started)
                statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
                if r.status_code >= 500:
                    failures.append(f"{r.status_code}: {r.text[:200]}")
                elif r.status_code == 202:
                    client.delete(f"/v1/jobs/{r.json()['id']}")
                if inputs % 50 == 0:
                    peak_rss = max(peak_rss, _rss_kb(rss_file))
            peak_rss = max(peak_rss, _rss_kb(rss_file))
    latencies.sort()
    return {
        "target": "upload",
        "seconds": seconds,
        "inputs": inputs,
        "statuses": {str(k): v for k, v in sorted(statuses.items())},
        "server_errors": sum(v for k, v in statuses.items() if k >= 500),
        "connection_failures": sum(1 for f in failures if not f[:3].isdigit()),
        "p99_latency_ms": round(1000 * latencies[int(0.99 * (len(latencies) - 1))], 1) if latencies else None,
        "api_peak_rss_mb": round(peak_rss / 1024, 1),
        "failures": failures[:10],
    }


def _rss_kb(status: Path) -> int:
    try:
        return int(re.search(r"VmRSS:\s+(\d+)", status.read_text()).group(1))
    except (OSError, AttributeError):
        return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        _child([sys.argv[0], *argv[1:]])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=300, help="total time, split 2:1 readers:upload")
    parser.add_argument("--target", choices=["both", "readers", "upload"], default="both")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--keep", type=Path, default=Path("bench-out/fuzz"), help="where failing and slowest inputs are copied"
    )
    args = parser.parse_args(argv)
    share = {"both": (2 / 3, 1 / 3), "readers": (1, 0), "upload": (0, 1)}[args.target]
    reports = []
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        if share[0]:
            reports.append(fuzz_readers(args.seconds * share[0], Path(tmp) / "readers", args.seed, args.keep))
            print(json.dumps(reports[-1]), flush=True)
        if share[1]:
            reports.append(fuzz_upload(args.seconds * share[1], Path(tmp) / "upload", args.seed))
            print(json.dumps(reports[-1]), flush=True)
    bad = sum(r.get("crashes", 0) + r.get("server_errors", 0) + r.get("connection_failures", 0) for r in reports)
    summary = {
        "inputs": sum(r["inputs"] for r in reports),
        "crashes": sum(r.get("crashes", 0) for r in reports),
        "server_errors": sum(r.get("server_errors", 0) for r in reports),
        "failed": bad > 0,
    }
    print(json.dumps(summary))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
