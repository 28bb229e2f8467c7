"""The `virtual` back-end in real time: the firmware ELF in a wall-clock virtual Mega,
reached through its pty by the same serial link a real board uses.

The rig owns the harness: it starts it on `open()` and stops it on `close()`. With a
`bootloader` (and a `flash_image` file) the chip boots the Mega's STK500v2 bootloader
first, so `hil firmware flash --port PTY` works against it; see docs/virtual_mega.md.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import ClassVar

from hil.backends.base import RigError
from hil.backends.serial import RealtimeRig
from hil.criteria import Backend
from hil.protocol import Hello
from hil.virtual_mega import HarnessError, Heartbeat, RealtimeMega

# How long an error's explanation waits for a dying harness to report its exit.
EXPLAIN_WAIT_S = 0.5


class VirtualRealtimeRig(RealtimeRig):
    backend: ClassVar[Backend] = "virtual"

    def __init__(
        self,
        firmware: str | os.PathLike[str] | None,
        *,
        bootloader: str | os.PathLike[str] | None = None,
        flash_image: str | os.PathLike[str] | None = None,
        reset_on_open: bool = True,
        harness_args: tuple[str, ...] = (),
        harness_fifo_priority: int | None = 40,
        hold_stalls: bool = True,
        hold_after_us: int | None = None,
        **options: object,
    ) -> None:
        super().__init__(**options)  # type: ignore[arg-type]
        if firmware is None and bootloader is None:
            raise ValueError("firmware: give an ELF/HEX, or a bootloader with a flash image")
        self.firmware = Path(firmware) if firmware is not None else None
        self.bootloader = bootloader
        self.flash_image = flash_image
        self.reset_on_open = reset_on_open
        self.harness_args = harness_args
        self.harness_fifo_priority = harness_fifo_priority
        # Hold the chip while the loop is stalled (docs/virtual_mega.md): the loop's
        # heartbeat, shared with the harness. Off = a stall starves the firmware as it
        # would a real board (the loop's stall rule).
        self.hold_stalls = hold_stalls
        self.hold_after_us = hold_after_us
        self.harness_sched = "SCHED_OTHER"
        self.mega: RealtimeMega | None = None
        self.final_status: list[str] = []  # the harness's status lines, kept at close

    def start_harness(self) -> RealtimeMega:
        """Start the harness only (e.g. to flash it before `open`); idempotent."""
        if self.mega is None:
            args = list(self.harness_args)
            if self.hold_stalls:
                self._hb = self._hb or Heartbeat()
                args += ["--heartbeat", self._hb.path]
                if self.hold_after_us is not None:
                    args += ["--hold-after-us", str(self.hold_after_us)]
            try:
                self.mega = RealtimeMega.start(
                    self.firmware,
                    *args,
                    bootloader=self.bootloader,
                    flash_image=self.flash_image,
                    reset_on_open=self.reset_on_open,
                )
            except HarnessError as e:
                raise RigError(f"virtual Mega: {e}") from e
            if self.harness_fifo_priority is not None:
                # Under load a SCHED_OTHER harness falls behind the wall clock and drops
                # the lag ("slips"), which moves the firmware's tick phase; below the
                # loop's priority it still never delays the loop.
                try:
                    os.sched_setscheduler(
                        self.mega.pid, os.SCHED_FIFO, os.sched_param(self.harness_fifo_priority)
                    )
                    self.harness_sched = f"SCHED_FIFO {self.harness_fifo_priority}"
                except OSError as e:
                    self.harness_sched = f"SCHED_OTHER (FIFO refused: {e})"
        return self.mega

    def port_path(self) -> str:
        return self.start_harness().pty_path

    def open(self) -> Hello:
        try:
            return super().open()
        except BaseException:
            self.close()
            raise

    def explain(self, err: RigError) -> RigError:
        # When the pty vanished because the harness died, its exit reason is the news.
        # The EOF on the pty can reach us a moment before the kernel reaps the process:
        # give it a bounded moment to say so.
        if self.mega is not None:
            deadline = time.monotonic() + EXPLAIN_WAIT_S
            while (reason := self.mega.poll()) is None and time.monotonic() < deadline:
                time.sleep(0.01)
            if reason is not None:
                return RigError(f"virtual Mega exited ({reason}); link: {err}")
        return err

    def check_alive(self) -> None:
        if self.mega is not None and (reason := self.mega.poll()) is not None:
            raise RigError(f"virtual Mega exited: {reason}")

    def holds(self) -> list[int] | None:
        if self._hb is None:
            return None
        return self.mega.holds() if self.mega is not None else []

    def harness_status(self) -> list[str]:
        return self.mega.status_lines() if self.mega is not None else []

    def describe(self) -> dict[str, object]:
        d = super().describe()
        d["firmware"] = str(self.firmware) if self.firmware is not None else None
        d["bootloader"] = str(self.bootloader) if self.bootloader is not None else None
        d["harness_pid"] = self.mega.pid if self.mega is not None else None
        d["harness_sched"] = self.harness_sched
        d["hold_stalls"] = self.hold_stalls
        return d

    def close(self) -> None:
        super().close()
        if self.mega is not None:
            self.mega.stop()
            self.final_status = self.mega.status_lines()
            self.mega = None
        if self._hb is not None:
            self._hb.close()
            self._hb = None
