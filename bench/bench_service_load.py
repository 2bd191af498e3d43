"""Load benchmark: N concurrent submissions of narrow_passage against a real service.

Starts `python -m gcs_service serve` on a free port with a fresh data directory, waits for
/readyz, opens the live stream, fires N submissions at once, and records for each mission the
time from just before its POST to its `planned` event on the stream. Checks that no mission is
lost (every accepted id reaches a final status and is in the database listing).

Progress on stderr; one JSON object as the last line of stdout:
{"missions", "planned", "failed", "lost", "workers", "p50_s", "p99_s", "max_s",
 "planner_p50_s", "planner_max_s" (time on a worker per plan), "submit_p50_ms",
 "submit_p99_ms", "wall_s", "throughput_per_s"}.

Usage: .venv/bin/python bench/bench_service_load.py [--missions 50] [--workers 0]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from corridor_gcs.harness import free_port

ROOT = Path(__file__).resolve().parents[1]


def _pct(xs: list[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100])."""
    s = sorted(xs)
    k = max(0, min(len(s) - 1, math.ceil(q / 100 * len(s)) - 1))
    return s[k]


async def _wait_ready(url: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    async with httpx.AsyncClient(timeout=2) as c:
        while time.monotonic() < deadline:
            try:
                if (await c.get(f"{url}/readyz")).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            await asyncio.sleep(0.1)
    raise RuntimeError(f"service at {url} not ready after {timeout_s} s")


async def _run(url: str, n: int, doc: dict) -> dict:
    final: dict[str, tuple[str, float]] = {}
    connected = asyncio.Event()
    all_done = asyncio.Event()
    expected: set[str] = set()

    async def listen() -> None:
        async with httpx.AsyncClient(timeout=None) as c, c.stream("GET", f"{url}/v1/stream") as r:
            event = None
            async for line in r.aiter_lines():
                if line.startswith(": connected"):
                    connected.set()
                elif line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: ") and event == "mission":
                    data = json.loads(line[6:])
                    if data["status"] in ("planned", "failed"):
                        final[data["id"]] = (data["status"], time.perf_counter())
                        if expected and expected <= set(final):
                            all_done.set()
                            return

    listener = asyncio.create_task(listen())
    await asyncio.wait_for(connected.wait(), 10)
    submitted: dict[str, float] = {}
    submit_ms: list[float] = []
    limits = httpx.Limits(max_connections=n)

    async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits) as c:
        async def submit(k: int) -> None:
            t0 = time.perf_counter()
            r = await c.post("/v1/missions", json=dict(doc, name=f"load-{k}"))
            submit_ms.append((time.perf_counter() - t0) * 1e3)
            r.raise_for_status()
            submitted[r.json()["id"]] = t0

        t_start = time.perf_counter()
        await asyncio.gather(*(submit(k) for k in range(n)))
        expected.update(submitted)
        if expected <= set(final):
            all_done.set()
        print(f"{n} submissions accepted in {time.perf_counter() - t_start:.2f} s",
              file=sys.stderr)
        try:
            await asyncio.wait_for(all_done.wait(), 600)
        finally:
            listener.cancel()
        wall = max(t for _, t in final.values()) - t_start
        listed = (await c.get("/v1/missions", params={"limit": 1000})).json()["missions"]
    in_db = {m["id"] for m in listed}
    planner_s = [m["metrics"]["planner_wall_s"] for m in listed
                 if m["id"] in submitted and m["status"] == "planned"]
    latencies = [final[i][1] - t0 for i, t0 in submitted.items() if final[i][0] == "planned"]
    return {
        "missions": n,
        "planned": sum(1 for s, _ in final.values() if s == "planned"),
        "failed": sum(1 for s, _ in final.values() if s == "failed"),
        "lost": len(set(submitted) - set(final)) + len(set(submitted) - in_db),
        "p50_s": round(_pct(latencies, 50), 3),
        "p99_s": round(_pct(latencies, 99), 3),
        "max_s": round(max(latencies), 3),
        "planner_p50_s": round(_pct(planner_s, 50), 3),
        "planner_max_s": round(max(planner_s), 3),
        "submit_p50_ms": round(_pct(submit_ms, 50), 1),
        "submit_p99_ms": round(_pct(submit_ms, 99), 1),
        "wall_s": round(wall, 3),
        "throughput_per_s": round(n / wall, 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions", type=int, default=50)
    parser.add_argument("--workers", type=int, default=0, help="0 = one per core")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from planning_core.scenarios import load_scenario

    doc = load_scenario("narrow_passage")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "serve.log"
        with log.open("wb") as f:
            proc = subprocess.Popen(
                [sys.executable, "-m", "gcs_service", "serve", "--port", str(port), "--data-dir",
                 str(Path(tmp) / "data"), "--workers", str(args.workers), "--log-level",
                 "warning", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
                cwd=ROOT, env=dict(os.environ), stdout=subprocess.DEVNULL, stderr=f)
        try:
            t0 = time.perf_counter()
            asyncio.run(_wait_ready(url, 120))
            print(f"service ready in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
            with httpx.Client(timeout=5) as c:
                workers = c.get(f"{url}/readyz").json()["workers"]
            result = asyncio.run(_run(url, args.missions, doc))
            result["workers"] = workers
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    print(f"planned {result['planned']}/{result['missions']}, lost {result['lost']}, "
          f"p50 {result['p50_s']} s, p99 {result['p99_s']} s", file=sys.stderr)
    print(json.dumps(result))
    return 0 if result["lost"] == 0 and result["planned"] == result["missions"] else 1


if __name__ == "__main__":
    sys.exit(main())
