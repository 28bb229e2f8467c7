"""`native` back-end: the firmware runtime + control laws + codec, host build, in-process.

Loads `firmware/build/libbicycle_core.so` (or $BICYCLE_CORE_LIB) with ctypes and drives
the very `rt_*` code the Mega runs, through `firmware/runtime/host_shim.c`: the SENSOR
frame's bytes go through `rt_rx` (so the firmware's decoder is exercised too), one
`host_rig_period` call is one Timer1 period, and the frames it emits come back as bytes
that the host decoder reads. There is no cycle counter and no wire: the ACTUATOR's
`cycles` is 0 (the trace records −1, "not reported"), round trip and deadline misses
are not measured, and the simulated clock advances exactly one period per call.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

from hil.backends.base import LockstepRig, PeriodIO, Received, RigError
from hil.controllers import library_path
from hil.protocol import Hello, StreamDecoder

_TAKE_CAP = 4096
RESET_POWER_ON = 0x01


class _Lib:
    def __init__(self, path: Path) -> None:
        if not path.is_file():
            raise RigError(f"native: {path} not found (build it: make -C firmware host)")
        lib = ctypes.CDLL(str(path))
        try:
            self.size = lib.host_rig_size
            self.init = lib.host_rig_init
            self.rx = lib.host_rig_rx
            self.period = lib.host_rig_period
            self.take = lib.host_rig_take
            self.lost = lib.host_rig_lost
        except AttributeError:
            raise RigError(
                f"native: {path} lacks host_rig_* (runtime/host_shim.c): rebuild it "
                "(make -C firmware host)"
            ) from None
        self.size.restype = ctypes.c_size_t
        self.size.argtypes = []
        self.init.argtypes = [ctypes.c_void_p, ctypes.c_uint8]
        self.rx.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_uint16]
        self.period.argtypes = [
            ctypes.c_void_p,
            ctypes.POINTER(ctypes.c_int16),
            ctypes.POINTER(ctypes.c_int16),
        ]
        self.take.restype = ctypes.c_uint16
        self.take.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint16]
        self.lost.restype = ctypes.c_uint16
        self.lost.argtypes = [ctypes.c_void_p]
        # Batched lockstep (hil.loop.lockstep_batch); absent from older builds.
        self.period_batch = getattr(lib, "host_rig_period_batch", None)
        self.batch_io_size = getattr(lib, "host_batch_io_size", None)
        self.vec = {name: getattr(lib, f"host_vec_{name}", None) for name in ("sin", "tanh", "exp")}
        if self.period_batch is not None:
            self.period_batch.restype = None
            self.period_batch.argtypes = [
                ctypes.c_void_p,
                ctypes.c_size_t,
                ctypes.c_uint32,
                ctypes.c_uint16,
                ctypes.c_void_p,
            ]
        if self.batch_io_size is not None:
            self.batch_io_size.restype = ctypes.c_size_t
            self.batch_io_size.argtypes = []
        for fn in self.vec.values():
            if fn is not None:
                fn.restype = None
                fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32]


@lru_cache(maxsize=4)
def load_library(path: Path) -> _Lib:
    """The host build at `path`, loaded once per process."""
    return _Lib(path)


class NativeRig(LockstepRig):
    backend: ClassVar = "native"
    has_firmware_clock: ClassVar[bool] = False

    def __init__(self, library: str | Path | None = None, *, memory: Any = None) -> None:
        """`memory`: where the rig's state lives, a ctypes pointer to host_rig_size()
        bytes the caller keeps alive (a batch lays its rigs out in one buffer); default
        a buffer of the rig's own."""
        super().__init__()
        self.library = Path(library) if library is not None else library_path()
        self._lib: _Lib | None = None
        self._mem: Any = None
        self._memory = memory
        self._dec = StreamDecoder()
        self._out = ctypes.create_string_buffer(_TAKE_CAP)
        self._dl = ctypes.c_int16()
        self._dd = ctypes.c_int16()
        self._pending = bytearray()
        self._k = 0  # periods run

    @property
    def decoder(self) -> StreamDecoder:
        """The host decoder of the frames from the runtime (bad frames by reason)."""
        return self._dec

    @property
    def t(self) -> float:
        return self._k * self.period_s

    def open(self) -> Hello:
        self._lib = load_library(self.library)
        self._mem = (
            self._memory
            if self._memory is not None
            else ctypes.create_string_buffer(self._lib.size())
        )
        self._lib.init(self._mem, RESET_POWER_ON)
        for r in self._collect():
            self._note(r)
        if self.hello is None:
            raise RigError("native: the runtime sent no HELLO at init")
        return self.hello

    def close(self) -> None:
        self._mem = None
        self._lib = None

    def _collect(self) -> list[Received]:
        assert self._lib is not None and self._mem is not None
        out: list[Received] = []
        t = self.t
        take, mem, buf = self._lib.take, self._mem, self._out
        while True:
            n = take(mem, buf, _TAKE_CAP)
            if n:
                # string_at copies the n bytes taken, not the whole buffer as .raw does.
                out += [Received(m, t) for m in self._dec.feed(ctypes.string_at(buf, n))]
            if n < _TAKE_CAP:  # the queue is empty now: no second call to learn it
                return out

    def send(self, data: bytes) -> None:
        self._pending += data

    def _run_period(self, frames: Sequence[bytes]) -> list[Received]:
        lib, mem = self._lib, self._mem
        if lib is None or mem is None:
            raise RigError("native: rig is not open")
        if self._pending:
            lib.rx(mem, bytes(self._pending), len(self._pending))
            self._pending.clear()
        for f in frames:
            lib.rx(mem, f, len(f))
        lib.period(mem, ctypes.byref(self._dl), ctypes.byref(self._dd))
        self._k += 1
        return self._collect()

    def wait(self, seconds: float) -> list[Received]:
        n = max(1, round(seconds / self.period_s))
        out: list[Received] = []
        for _ in range(n):
            out += self._run_period(())
        return out

    def period(self, frames: Sequence[bytes]) -> PeriodIO:
        return PeriodIO(received=self._run_period(frames))

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "library": str(self.library)}
