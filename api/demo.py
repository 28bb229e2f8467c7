"""`hil demo`: the service on its embedded defaults runs the built-in `paper` campaign.

A SQLite database in a temporary data directory, `hil serve` as a subprocess with one
local agent on the virtual Mega (the firmware ELF in simavr, lockstep), a token, the
campaign submitted over REST, followed with a progress line; then the comparison table
and where the report and the API docs are.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from api.config import Settings


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _bar(done: int, total: int, width: int = 30) -> str:
    n = round(width * done / total) if total else 0
    return "#" * n + "." * (width - n)


def run_demo(args: argparse.Namespace) -> int:
    from api import auth, db
    from hil.report import PAPER_TABLE1_RMSE_DEG

    data_dir = (
        Path(args.data_dir)
        if getattr(args, "data_dir", None)
        else Path(tempfile.mkdtemp(prefix="hil-demo-"))
    )
    port = getattr(args, "port", None) or _free_port()
    url = f"http://127.0.0.1:{port}"
    settings = Settings(data_dir=data_dir)
    engine = db.make_engine(settings.db_url)
    db.migrate(engine)
    with db.transaction(db.session_factory(engine)) as s:
        _row, token = auth.create_token(s, name=f"demo-{int(time.time())}", role="operator")
    engine.dispose()
    print(
        f"hil demo: service at {url} on SQLite in {data_dir}, local agent on the virtual "
        "Mega (lockstep)",
        flush=True,
    )
    log = open(data_dir / "serve.log", "wb")  # noqa: SIM115 (lives as long as the server)
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil.cli",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(data_dir),
            "--rig",
            "local-virtual:virtual",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    h = {"Authorization": f"Bearer {token}"}
    try:
        with httpx.Client(base_url=url, headers=h, timeout=30) as c:
            _wait_up(c, server)
            r = c.post(
                "/campaigns", json={"campaign": "paper", "backend": "virtual", "mode": "lockstep"}
            )
            if r.status_code != 202:
                print(f"hil demo: campaign refused: {r.status_code} {r.text}", file=sys.stderr)
                return 2
            cid = r.json()["id"]
            print(f"POST /campaigns -> 202, campaign {cid} ({r.json()['runs']} runs)")
            camp = _follow(c, cid, server)
            runs = c.get("/runs", params={"campaign_id": cid, "limit": 500}).json()["items"]
        _print_table(runs, PAPER_TABLE1_RMSE_DEG)
        counts = ", ".join(f"{k} {v}" for k, v in sorted(camp["progress"]["by_state"].items()))
        print(f"campaign {cid}: {camp['state']} ({counts})")
        if camp.get("report"):
            print(f"report: {data_dir / 'campaigns' / str(cid) / 'report' / 'index.html'}")
            print(
                f"        {url}{camp['report']['index.html']} (JUnit: "
                f"{url}{camp['report']['junit.xml']})"
            )
        print(f"API docs: {url}/docs  (token for this demo: {token})")
        if getattr(args, "keep_serving", False):
            print("serving until Ctrl-C ...", flush=True)
            with contextlib.suppress(KeyboardInterrupt):
                server.wait()
        else:
            print(f"(the service stops now; `hil serve --data-dir {data_dir}` reopens all this)")
        bad = camp["progress"]["by_state"].keys() - {"passed", "failed"}
        return 2 if bad else 0
    finally:
        server.terminate()
        try:
            server.wait(15)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


def _wait_up(c: httpx.Client, server: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"hil demo: the service exited ({server.returncode}); see serve.log")
        try:
            if c.get("/health").status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise SystemExit("hil demo: the service did not come up within 60 s")


def _follow(c: httpx.Client, cid: int, server: subprocess.Popen[bytes]) -> dict[str, Any]:
    tty = sys.stdout.isatty()
    last_done = -1
    while True:
        if server.poll() is not None:
            raise SystemExit(f"hil demo: the service exited ({server.returncode})")
        camp = c.get(f"/campaigns/{cid}").json()
        p = camp["progress"]
        st = p["by_state"]
        running = c.get(
            "/runs", params={"campaign_id": cid, "state": "running", "limit": 1}
        ).json()["items"]
        now = running[0]["case"] if running else ""
        line = (
            f"[{_bar(p['done'], p['total'])}] {p['done']}/{p['total']}  passed "
            f"{st.get('passed', 0)} failed {st.get('failed', 0)} error "
            f"{st.get('error', 0)}  {now}"
        )
        if tty:
            print("\r" + line[:110].ljust(110), end="", flush=True)
        elif p["done"] != last_done:  # a log, not a terminal: one line per finished run
            print(line, flush=True)
        last_done = p["done"]
        if camp["state"] in ("finished", "cancelled"):
            if tty:
                print()
            return camp
        time.sleep(0.5)


def _print_table(runs: list[dict[str, Any]], paper: dict[str, float]) -> None:
    scenarios = list(dict.fromkeys(r["scenario_name"] for r in runs))
    controllers = list(dict.fromkeys(r["controller"] for r in runs))
    cell = {(r["scenario_name"], r["controller"]): r for r in runs}
    print("\nLean RMSE (deg, paper eq. 60) per scenario x controller; verdict in brackets")
    head = f"{'controller':<10}" + "".join(f"{s:>24}" for s in scenarios) + f"{'paper T1':>10}"
    print(head)
    print("-" * len(head))
    for ctl in controllers:
        row = f"{ctl:<10}"
        for sc in scenarios:
            r = cell.get((sc, ctl))
            v = (r or {}).get("metrics", {}).get("lean_rmse_deg")
            txt = "—" if v is None else f"{v:.3f}"
            row += f"{txt + ' [' + (r['state'] if r else '?') + ']':>24}"
        ref = paper.get(ctl)
        row += f"{'' if ref is None else f'{ref:.4f}':>10}"
        print(row)
    print()
