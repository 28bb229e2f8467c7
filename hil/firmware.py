"""Build and flash the firmware; report its memory use including a stack estimate.

Stdlib only, so the firmware Makefile can run it as a script
(`python3 hil/firmware.py memory ELF OBJDIR`) before any venv exists.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = REPO / "firmware"
ELF_PATH = FIRMWARE_DIR / "build" / "bicycle_fw.elf"
HEX_PATH = FIRMWARE_DIR / "build" / "bicycle_fw.hex"

RAM_BYTES = 8192  # ATmega2560 internal SRAM
RAM_BUDGET = 0.75  # of RAM, stack estimate included
# Per call into code without a .su file (libgcc float routines, libc): they push a
# few registers; 16 bytes each covers avr-libc's soft-float entry points.
UNKNOWN_CALLEE_BYTES = 16
# Indirect calls (icall/eicall) in the runtime go through rt_io_t to these HAL functions.
INDIRECT_TARGETS = ("emit", "emit_actuator", "select_source")

AVRDUDE_BAUD = 115200


class FirmwareError(RuntimeError):
    """Building or flashing failed; the message says why."""


# ---- build --------------------------------------------------------------------------


def build(make: str = "make") -> Path:
    """`make -C firmware avr`; returns the .hex path."""
    try:
        proc = subprocess.run(
            [make, "-C", str(FIRMWARE_DIR), "avr"], capture_output=True, text=True, check=False
        )
    except FileNotFoundError:
        raise FirmwareError(f"build: {make!r} not found") from None
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-20:])
        raise FirmwareError(f"build failed (make exit {proc.returncode}):\n{tail}")
    if not HEX_PATH.is_file():
        raise FirmwareError(f"build: make succeeded but {HEX_PATH} is missing")
    return HEX_PATH


# ---- flash --------------------------------------------------------------------------


def avrdude_command(
    port: str, hex_path: Path, *, avrdude: str = "avrdude", baud: int = AVRDUDE_BAUD
) -> list[str]:
    """The avrdude invocation for the Mega 2560's STK500v2 ("wiring") bootloader.

    `-D` skips the chip erase: the bootloader erases page by page as it writes.
    """
    if not port:
        raise ValueError("port: empty")
    if baud <= 0:
        raise ValueError(f"baud: {baud} is not positive")
    return [
        avrdude,
        "-c",
        "wiring",
        "-p",
        "atmega2560",
        "-P",
        port,
        "-b",
        str(baud),
        "-D",
        "-U",
        f"flash:w:{hex_path}:i",
    ]


_VERIFIED = re.compile(r"\bbytes of flash verified\b|\bflash verified\b", re.IGNORECASE)


def judge_avrdude(returncode: int, output: str) -> None:
    """Raise FirmwareError unless avrdude exited 0 *and* reported verification.

    avrdude prints `ioctl("TIOCMGET")` errors on a pty (no modem lines) yet
    succeeds, so error lines alone are not a verdict.
    """
    lines = [ln for ln in output.strip().splitlines() if ln.strip()]
    tail = "\n".join(lines[-8:])
    if returncode != 0:
        raise FirmwareError(f"flash failed (avrdude exit {returncode}):\n{tail}")
    if not _VERIFIED.search(output):
        raise FirmwareError(f"flash not verified (avrdude exit 0 without 'verified'):\n{tail}")


@dataclass(frozen=True)
class FlashResult:
    port: str
    hex_path: Path
    output: str


def flash(
    port: str,
    hex_path: Path | None = None,
    *,
    avrdude: str = "avrdude",
    baud: int = AVRDUDE_BAUD,
    timeout_s: float = 60.0,
) -> FlashResult:
    """Write and verify `hex_path` (default: the built image) through the bootloader."""
    hex_path = Path(hex_path) if hex_path is not None else HEX_PATH
    if not hex_path.is_file():
        raise FirmwareError(f"hex: {hex_path} does not exist (run `hil firmware build`)")
    cmd = avrdude_command(port, hex_path, avrdude=avrdude, baud=baud)
    # avrdude 7.1 spins at 100 % CPU after failing to open a missing port instead of
    # exiting (measured), so a missing device path is refused before it starts.
    if "/" in port and not Path(port).exists():
        raise FirmwareError(f"port: {port} does not exist")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    except FileNotFoundError:
        raise FirmwareError(f"avrdude: {avrdude!r} not found (apt-get install avrdude)") from None
    except subprocess.TimeoutExpired:
        raise FirmwareError(f"flash: avrdude did not finish within {timeout_s:g} s") from None
    output = proc.stdout + proc.stderr
    judge_avrdude(proc.returncode, output)
    return FlashResult(port, hex_path, output)


# ---- memory ------------------------------------------------------------------------


@dataclass(frozen=True)
class MemoryReport:
    flash: int  # .text + .data
    static_ram: int  # .data + .bss + .noinit
    stack_main: int  # deepest call chain from main
    stack_isr: int  # deepest interrupt handler chain (no nesting: ISRs run with I = 0)
    chain: tuple[str, ...]  # the deepest main chain

    @property
    def ram_total(self) -> int:
        return self.static_ram + self.stack_main + self.stack_isr

    @property
    def ram_fraction(self) -> float:
        return self.ram_total / RAM_BYTES

    def lines(self) -> list[str]:
        return [
            f"flash: {self.flash} B",
            f"RAM static (.data+.bss+.noinit): {self.static_ram} B",
            f"stack estimate: main {self.stack_main} B + ISR {self.stack_isr} B "
            f"(chain: {' > '.join(self.chain)})",
            f"RAM total incl. stack: {self.ram_total} B = {100 * self.ram_fraction:.1f} % "
            f"of {RAM_BYTES} B (budget {100 * RAM_BUDGET:.0f} %)",
        ]


def _section_sizes(elf: Path, size_tool: str) -> dict[str, int]:
    out = subprocess.run([size_tool, "-A", str(elf)], capture_output=True, text=True, check=True)
    sizes: dict[str, int] = {}
    for line in out.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def _stack_usage(objdir: Path) -> dict[str, int]:
    """Frame sizes from gcc's -fstack-usage files (they include the return address)."""
    frames: dict[str, int] = {}
    for su in objdir.rglob("*.su"):
        for line in su.read_text().splitlines():
            fields = line.split("\t")
            if len(fields) >= 2 and fields[1].isdigit():
                name = fields[0].rsplit(":", 1)[-1]
                frames[name] = max(frames.get(name, 0), int(fields[1]))
    return frames


_CLONE_NO = re.compile(r"\.\d+$")
_FUNC = re.compile(r"^[0-9a-f]+ <([^>]+)>:$")
_CALL = re.compile(r"\t(?:call|rcall|jmp|rjmp)\t.*<([^>+]+)>")
_ICALL = re.compile(r"\t(?:e?icall|e?ijmp)\b")


def _call_graph(elf: Path, objdump: str) -> dict[str, set[str]]:
    out = subprocess.run([objdump, "-d", str(elf)], capture_output=True, text=True, check=True)
    graph: dict[str, set[str]] = {}
    current: str | None = None
    for line in out.stdout.splitlines():
        m = _FUNC.match(line)
        if m:
            current = m.group(1)
            graph.setdefault(current, set())
            continue
        if current is None:
            continue
        c = _CALL.search(line)
        if c and c.group(1) != current:
            graph[current].add(c.group(1))
        elif _ICALL.search(line):
            graph[current].update(INDIRECT_TARGETS)
    return graph


def _deepest(
    fn: str, graph: dict[str, set[str]], frames: dict[str, int], memo: dict, stack: set[str]
) -> tuple[int, tuple[str, ...]]:
    if fn in memo:
        return memo[fn]
    if fn in stack:
        raise FirmwareError(f"stack estimate: recursion through {fn}")
    stack.add(fn)
    # gcc's .su names a clone "f.constprop" where the symbol is "f.constprop.2"
    own = frames.get(fn, frames.get(_CLONE_NO.sub("", fn), UNKNOWN_CALLEE_BYTES))
    best: tuple[int, tuple[str, ...]] = (0, ())
    for callee in graph.get(fn, ()):
        d = _deepest(callee, graph, frames, memo, stack)
        if d[0] > best[0]:
            best = d
    stack.discard(fn)
    memo[fn] = (own + best[0], (fn, *best[1]))
    return memo[fn]


def memory_report(
    elf: Path = ELF_PATH,
    objdir: Path | None = None,
    *,
    size_tool: str = "avr-size",
    objdump: str = "avr-objdump",
) -> MemoryReport:
    """Static sections plus a worst-case stack from -fstack-usage over the call graph."""
    objdir = objdir if objdir is not None else elf.parent / "avr"
    sizes = _section_sizes(elf, size_tool)
    frames = _stack_usage(objdir)
    if not frames:
        raise FirmwareError(f"stack estimate: no .su files under {objdir} (-fstack-usage?)")
    graph = _call_graph(elf, objdump)
    memo: dict = {}
    main_depth, chain = _deepest("main", graph, frames, memo, set())
    isr_depth = 0
    for fn in graph:
        if fn.startswith("__vector_") and fn in frames:
            isr_depth = max(isr_depth, _deepest(fn, graph, frames, memo, set())[0])
    data = sizes.get(".data", 0)
    return MemoryReport(
        flash=sizes.get(".text", 0) + data,
        static_ram=data + sizes.get(".bss", 0) + sizes.get(".noinit", 0),
        stack_main=main_depth,
        stack_isr=isr_depth,
        chain=chain,
    )


# ---- `hil firmware ...` -----------------------------------------------------------


def _cmd_build(args: argparse.Namespace) -> int:
    try:
        hex_path = build()
        rep = memory_report()
    except FirmwareError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"built {hex_path}")
    for line in rep.lines():
        print(line)
    return 0


def _cmd_flash(args: argparse.Namespace) -> int:
    try:
        res = flash(args.port, args.hex, avrdude=args.avrdude, baud=args.baud)
    except (FirmwareError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"flashed and verified {res.hex_path} on {res.port}")
    return 0


def add_cli(sub: argparse._SubParsersAction) -> None:
    """Register `hil firmware build` and `hil firmware flash` on the `hil` parser."""
    fw = sub.add_parser("firmware", help="build or flash the ATmega2560 firmware")
    fsub = fw.add_subparsers(dest="firmware_command", required=True)
    b = fsub.add_parser("build", help="make the .elf/.hex and print flash/RAM use")
    b.set_defaults(func=_cmd_build)
    f = fsub.add_parser("flash", help="write and verify the .hex through the bootloader")
    f.add_argument("--port", required=True, help="serial port, e.g. /dev/ttyACM0 or a pty")
    f.add_argument("--hex", type=Path, default=None, help=f"image (default {HEX_PATH})")
    f.add_argument("--baud", type=int, default=AVRDUDE_BAUD)
    f.add_argument("--avrdude", default="avrdude", help="avrdude executable")
    f.set_defaults(func=_cmd_flash)


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hil.firmware")
    sub = p.add_subparsers(dest="cmd", required=True)
    mem = sub.add_parser("memory", help="print flash/RAM use with a stack estimate")
    mem.add_argument("elf", type=Path)
    mem.add_argument("objdir", type=Path)
    args = p.parse_args(argv)
    rep = memory_report(args.elf, args.objdir)
    for line in rep.lines():
        print(line)
    if rep.ram_fraction > RAM_BUDGET:
        print(f"error: RAM {rep.ram_total} B exceeds {100 * RAM_BUDGET:.0f} %", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(_main())
