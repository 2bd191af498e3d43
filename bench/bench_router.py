"""Planners across machines (issue 18, item 4): what the Zenoh router costs a plan query.

One querier asks one answering session `--queries` times in a row (`get` on
`gcs/planners/bench/plan`, 2 kB payload, a 2 kB reply: the size of a small mission and plan),
in three shapes, all on 127.0.0.1:

direct   the single-station shape: the answering peer connects to the querier's listener
router   both are Zenoh clients of `gcs_service.router` (tcp/, user/password and the access
         rules: what `python -m gcs_service router` runs)
tls      the same over tls/ with mutual TLS under the passwords (certificates made by openssl
         for the run; skipped without openssl)

Reported per shape: round trip p50 / p99 / max (ms) and queries per second. One JSON object on
the last stdout line; progress on stderr.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import zenoh  # noqa: E402
from _machine import machine  # noqa: E402

from gcs_service.router import open_router  # noqa: E402
from gcs_service.settings import Settings  # noqa: E402
from gcs_service.zenoh_auth import (  # noqa: E402
    CLIENT_USER,
    PLANNER_USER,
    ZenohAuth,
    make_config,
    tls_config,
)

TOKENS = {"api_token": "bench-api-token", "planner_token": "bench-planner-token",
          "station_token": "bench-station-token"}
PAYLOAD = b"x" * 2048


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _certs(tmp: Path) -> dict[str, Path] | None:
    if shutil.which("openssl") is None:
        return None

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
        "-days", "1", "-subj", "/CN=bench-ca")
    (tmp / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for n in ("router", "peer"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{n}.key", "-out", f"{n}.csr",
            "-subj", f"/CN={n}")
        run("x509", "-req", "-in", f"{n}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{n}.pem", "-days", "1", "-extfile", "san.ext")
    return {"ca": tmp / "ca.pem", **{f"{n}.{k}": tmp / f"{n}.{k}" for n in ("router", "peer")
                                     for k in ("pem", "key")}}


def _measure(querier: zenoh.Session, answerer: zenoh.Session, queries: int) -> dict:
    def on_query(q: zenoh.Query) -> None:
        q.reply(q.key_expr, PAYLOAD)
        q.drop()

    qbl = answerer.declare_queryable("gcs/planners/bench/plan", on_query, complete=True)
    try:
        time.sleep(1.0)
        for _ in range(20):  # warm the routes
            list(querier.get("gcs/planners/bench/plan", payload=PAYLOAD, timeout=5))
        rtts = []
        t0 = time.perf_counter()
        for _ in range(queries):
            t = time.perf_counter()
            replies = [r for r in querier.get("gcs/planners/bench/plan", payload=PAYLOAD,
                                              timeout=5) if r.ok]
            rtts.append(time.perf_counter() - t)
            assert len(replies) == 1
        wall = time.perf_counter() - t0
    finally:
        qbl.undeclare()
    ms = np.asarray(rtts) * 1000
    return {"queries": queries, "p50_ms": round(float(np.percentile(ms, 50)), 3),
            "p99_ms": round(float(np.percentile(ms, 99)), 3),
            "max_ms": round(float(ms.max()), 3), "per_s": round(queries / wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--queries", type=int, default=1000)
    args = ap.parse_args()
    out: dict = {"bench": "router", "machine": machine(),
                 "zenoh": importlib.metadata.version("eclipse-zenoh"),
                 "load_before": [round(x, 2) for x in os.getloadavg()]}

    ep = f"tcp/127.0.0.1:{_port()}"
    a = zenoh.open(make_config([ep], []))
    b = zenoh.open(make_config([], [ep]))
    out["direct"] = _measure(a, b, args.queries)
    print("direct", out["direct"], file=sys.stderr)
    b.close()
    a.close()

    ep = f"tcp/127.0.0.1:{_port()}"
    router = open_router(Settings(zenoh_listen=[ep], **TOKENS))
    a = zenoh.open(make_config([], [ep], ZenohAuth(CLIENT_USER, TOKENS["api_token"]),
                               mode="client"))
    b = zenoh.open(make_config([], [ep], ZenohAuth(PLANNER_USER, TOKENS["planner_token"]),
                               mode="client"))
    out["router"] = _measure(a, b, args.queries)
    print("router", out["router"], file=sys.stderr)
    for s in (b, a, router):
        s.close()

    with tempfile.TemporaryDirectory() as tmp:
        certs = _certs(Path(tmp))
        if certs is None:
            out["tls"] = "skipped: no openssl"
        else:
            ep = f"tls/127.0.0.1:{_port()}"
            router = open_router(Settings(
                zenoh_listen=[ep], zenoh_tls_root_ca=certs["ca"],
                zenoh_tls_certificate=certs["router.pem"],
                zenoh_tls_private_key=certs["router.key"], **TOKENS))
            tls = tls_config(Settings(zenoh_tls_root_ca=certs["ca"],
                                      zenoh_tls_certificate=certs["peer.pem"],
                                      zenoh_tls_private_key=certs["peer.key"]))
            a = zenoh.open(make_config([], [ep], ZenohAuth(
                CLIENT_USER, TOKENS["api_token"], tls=tls), mode="client"))
            b = zenoh.open(make_config([], [ep], ZenohAuth(
                PLANNER_USER, TOKENS["planner_token"], tls=tls), mode="client"))
            out["tls"] = _measure(a, b, args.queries)
            print("tls", out["tls"], file=sys.stderr)
            for s in (b, a, router):
                s.close()
    out["load_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
