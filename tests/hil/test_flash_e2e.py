"""End to end through the real bootloader: `hil firmware flash --port PTY` (real avrdude)
writes and verifies the firmware into a virtual Mega that boots the Mega's STK500v2
bootloader, then `hil run --backend serial --port PTY` sees the flashed build in HELLO
and runs the balance scenario in real time."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from host_stall_retry import retry_host_stalls

from hil.trace import Trace
from hil.virtual_mega import Heartbeat, RealtimeMega

REPO = Path(__file__).resolve().parents[2]
BOOTLOADER = Path(
    "/usr/share/arduino/hardware/arduino/avr/bootloaders/stk500v2/stk500boot_v2_mega2560.hex"
)
HEX = REPO / "firmware" / "build" / "bicycle_fw.hex"
BUILD_ID = REPO / "firmware" / "build" / "build_id.txt"

pytestmark = pytest.mark.skipif(
    not BOOTLOADER.is_file() or shutil.which("avrdude") is None,
    reason="needs arduino-core-avr's bootloader and avrdude",
)


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all", "sim"], check=True)


def _hil(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        check=False,
    )


def test_flash_then_run_on_the_flashed_build(tmp_path: Path) -> None:
    image = tmp_path / "flash.bin"
    # The board's heartbeat file, handed to `hil run --heartbeat`: a stall of the host
    # loop is then held by the virtual board as with the `virtual` back-end
    # (docs/virtual_mega.md); a real board has none and keeps the stall rule.
    hb = Heartbeat()
    with RealtimeMega.start(
        None, "--heartbeat", hb.path, bootloader=BOOTLOADER, flash_image=image
    ) as board:
        flashed = _hil(
            "firmware", "flash", "--port", board.pty_path, "--hex", str(HEX), timeout=120
        )
        assert flashed.returncode == 0, flashed.stdout + flashed.stderr
        out = tmp_path / "runs"

        def run_once() -> dict:
            run = _hil(
                "run",
                "balance",
                "--backend",
                "serial",
                "--mode",
                "realtime",
                "--port",
                board.pty_path,
                "--heartbeat",
                hb.path,
                "--set",
                "duration=5",
                "--json",
                "--out",
                str(out),
                timeout=120,
            )
            assert run.stdout.strip(), run.stderr
            rec = json.loads(run.stdout.strip().splitlines()[-1])
            # HELLO after the bootloader handed over: the build we just wrote (checked
            # on every attempt, a mismatch is never retried).
            meta = Trace.load(Path(rec["trace"])).meta
            assert meta["build_id"] == BUILD_ID.read_text().strip()
            return rec

        # A run cut by a host stall is run again on the same flashed board (at most 3);
        # any other error or a failed run is judged as it is (host_stall_retry).
        rec, cut = retry_host_stalls(run_once, lambda r: r["error"])
        assert board.poll() is None  # the board survived every session
    hb.close()
    meta = Trace.load(Path(rec["trace"])).meta
    assert rec["error"] is None, (rec["error"], cut)
    assert meta["rig"]["backend"] == "serial"
    rt = meta["loop"]["realtime"]
    assert rt["ticks"] > 0 and rt["sched_mode"]
    # RIBTC (the default law) fits its period in steady state (a period right after a
    # held host stall may carry a late SENSOR's decode too: tests/hil/loop/test_realtime.py)
    assert rt["fw_cycles"]["p99"] < 24_000, rt["fw_cycles"]
    assert rec["metrics"]["fell"] is False
    assert rt["ticks"] == round(5 / 0.0015)
