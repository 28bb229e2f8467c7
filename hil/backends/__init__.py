"""Rig back-ends behind one interface (`hil.backends.base.Rig`).

`open_backend(name, ...)` builds one by name; the runner and the CLI use it so a
scenario never needs to know which back-end ran it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hil.backends.base import (
    ConfigRejectedError,
    LockstepRig,
    PeriodIO,
    Received,
    Rig,
    RigConfig,
    RigError,
)

BACKENDS = ("virtual", "native", "serial")
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_ELF = REPO_ROOT / "firmware" / "build" / "bicycle_fw.elf"


def make_rig(
    backend: str,
    mode: str = "lockstep",
    *,
    port: str | None = None,
    firmware: str | Path | None = None,
    **options: Any,
) -> Rig:
    """An unopened rig. `lockstep` exists for `virtual` and `native`; `realtime` for
    `virtual` and `serial` (real-time back-ends, imported only when asked for)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r} unknown; known: {list(BACKENDS)}")
    if mode not in ("lockstep", "realtime"):
        raise ValueError(f"mode: {mode!r} unknown; known: ['lockstep', 'realtime']")
    if backend == "native":
        if mode != "lockstep":
            raise ValueError("mode: the native back-end has no wall clock; use lockstep")
        from hil.backends.native import NativeRig

        return NativeRig(**options)
    if backend == "virtual" and mode == "lockstep":
        from hil.backends.virtual_lockstep import VirtualLockstepRig

        return VirtualLockstepRig(firmware or DEFAULT_ELF, **options)
    if backend == "serial" and mode == "lockstep":
        raise ValueError("mode: a real board runs on its own clock; use --mode realtime")
    try:
        if backend == "virtual":
            from hil.backends.virtual_realtime import VirtualRealtimeRig  # type: ignore

            return VirtualRealtimeRig(firmware or DEFAULT_ELF, **options)  # type: ignore[no-any-return]
        from hil.backends.serial import SerialRig  # type: ignore

        if not port:
            raise ValueError("port: the serial back-end needs --port (e.g. /dev/ttyACM0)")
        return SerialRig(port, **options)  # type: ignore[no-any-return]
    except ImportError as e:
        raise ValueError(f"backend: {backend} {mode} is not available yet ({e})") from None


__all__ = [
    "BACKENDS",
    "DEFAULT_ELF",
    "ConfigRejectedError",
    "LockstepRig",
    "PeriodIO",
    "Received",
    "Rig",
    "RigConfig",
    "RigError",
    "make_rig",
]
