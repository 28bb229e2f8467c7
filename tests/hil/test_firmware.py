"""hil.firmware: avrdude invocation and verdicts, flash error paths, memory report."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hil import firmware
from hil.cli import build_parser
from hil.firmware import (
    ELF_PATH,
    RAM_BUDGET,
    FirmwareError,
    avrdude_command,
    flash,
    judge_avrdude,
    memory_report,
)

# What avrdude 7.1 prints flashing the virtual Mega through a pty (abridged).
PTY_SUCCESS = """\
avrdude OS error: ioctl("TIOCMGET"): Inappropriate ioctl for device
avrdude: AVR device initialized and ready to accept instructions
avrdude: device signature = 0x1e9801 (probably m2560)
avrdude: writing 27208 bytes flash ...
avrdude: 27208 bytes of flash written
avrdude: verifying flash memory against app.hex
avrdude: 27208 bytes of flash verified

avrdude done.  Thank you.
"""


def test_avrdude_command_exact() -> None:
    assert avrdude_command("/dev/ttyACM0", Path("/x/fw.hex")) == [
        "avrdude",
        "-c",
        "wiring",
        "-p",
        "atmega2560",
        "-P",
        "/dev/ttyACM0",
        "-b",
        "115200",
        "-D",
        "-U",
        "flash:w:/x/fw.hex:i",
    ]
    cmd = avrdude_command("/dev/pts/3", Path("a.hex"), avrdude="/opt/avrdude", baud=57600)
    assert cmd[0] == "/opt/avrdude" and cmd[cmd.index("-b") + 1] == "57600"


@pytest.mark.parametrize(("port", "baud", "field"), [("", 115200, "port"), ("p", 0, "baud")])
def test_avrdude_command_rejects_bad_arguments(port: str, baud: int, field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}"):
        avrdude_command(port, Path("a.hex"), baud=baud)


def test_judge_accepts_verified_despite_tiocmget_noise() -> None:
    judge_avrdude(0, PTY_SUCCESS)


def test_judge_rejects_nonzero_exit_with_tail() -> None:
    out = "avrdude: stk500v2_ReceiveMessage(): timeout\navrdude: stk500v2_getsync(): timeout\n"
    with pytest.raises(FirmwareError, match=r"exit 1[\s\S]*getsync"):
        judge_avrdude(1, out)


def test_judge_rejects_exit_zero_without_verification() -> None:
    out = PTY_SUCCESS.replace("27208 bytes of flash verified", "")
    with pytest.raises(FirmwareError, match="not verified"):
        judge_avrdude(0, out)


def test_flash_missing_hex(tmp_path: Path) -> None:
    with pytest.raises(FirmwareError, match=r"^hex: .*missing\.hex does not exist"):
        flash("/dev/null", tmp_path / "missing.hex")


def test_flash_missing_port_refused(tmp_path: Path) -> None:
    hexf = tmp_path / "a.hex"
    hexf.write_text(":00000001FF\n")
    with pytest.raises(FirmwareError, match=r"^port: .* does not exist"):
        flash(str(tmp_path / "no-such-tty"), hexf)


def test_flash_avrdude_not_found(tmp_path: Path) -> None:
    hexf = tmp_path / "a.hex"
    hexf.write_text(":00000001FF\n")
    master, slave = os.openpty()
    try:
        with pytest.raises(FirmwareError, match=r"^avrdude: .* not found"):
            flash(os.ttyname(slave), hexf, avrdude=str(tmp_path / "no-avrdude"))
    finally:
        os.close(master)
        os.close(slave)


def test_cli_wires_firmware_subcommands() -> None:
    p = build_parser()
    args = p.parse_args(["firmware", "flash", "--port", "/dev/ttyACM0", "--hex", "x.hex"])
    assert args.func is firmware._cmd_flash and args.port == "/dev/ttyACM0"
    assert args.hex == Path("x.hex") and args.baud == 115200
    assert p.parse_args(["firmware", "build"]).func is firmware._cmd_build
    with pytest.raises(SystemExit):
        p.parse_args(["firmware", "flash"])  # --port is required


@pytest.mark.skipif(not ELF_PATH.is_file(), reason="firmware not built (make firmware)")
def test_memory_report_of_built_image() -> None:
    rep = memory_report()
    assert rep.chain[0] == "main" and len(rep.chain) >= 3
    assert rep.stack_main > 0 and rep.stack_isr > 0
    assert rep.ram_total == rep.static_ram + rep.stack_main + rep.stack_isr
    assert 0 < rep.ram_fraction <= RAM_BUDGET
    assert rep.flash > 10_000
    assert any("RAM total" in line for line in rep.lines())
