"""The rig interface every back-end implements, and the configuration sent to a rig.

A rig is "something running the firmware's runtime that speaks the wire protocol":
a real Mega on a serial port, the firmware ELF in the virtual Mega, or the runtime's
host build in-process. The host only ever talks to it in frames, so configuration
(controller, parameters, lean limit, references, ARM) goes through CONFIG messages
whose ACKs are checked here, once, for every back-end.

Two clocks: lockstep rigs (`LockstepRig`) advance a simulated clock on request, so
`wait(seconds)` costs no wall time and every stamp is exact; real-time rigs wait on the
wall clock. Either way `wait` returns what the firmware sent meanwhile.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, ClassVar

from pydantic import BaseModel, ConfigDict, Field, field_validator

from hil.criteria import Backend, Mode
from hil.protocol import Ack, Config, ConfigError, ConfigOp, Fault, Hello, Message, Sensor, encode

if TYPE_CHECKING:
    from hil.scenario import Scenario

LEAN_LIMIT_MAX = 1.5708  # rad, RT_LEAN_LIMIT_MAX in runtime.h
LEAN_REF_MAX = 0.1745  # rad, RT_LEAN_REF_MAX
POS_REF_MAX = 1000.0  # m, RT_POS_REF_MAX


class RigError(RuntimeError):
    """The rig or its link broke (dead harness, vanished port, refused CONFIG, silence).

    Never a verdict on the controller: the runner turns it into an `error` outcome.
    """


class ConfigRejectedError(RigError):
    """The firmware NAKed a CONFIG; the message names the operation and the reason."""

    def __init__(self, op: int, index: int, err: int, what: str) -> None:
        self.op, self.index, self.err = op, index, err
        try:
            reason = ConfigError(err).name
        except ValueError:
            reason = f"error {err}"
        super().__init__(
            f"{what}: firmware refused CONFIG {_op_name(op)} (index {index}): {reason}"
        )


def _op_name(op: int) -> str:
    try:
        return ConfigOp(op).name
    except ValueError:
        return f"op {op}"


@dataclass(frozen=True, slots=True)
class Received:
    """One decoded frame from the firmware.

    `cycle`: firmware clock cycle at which the frame's last byte (its delimiter) left
    the chip, when the back-end knows it (lockstep virtual Mega), else None.
    `t`: seconds on the rig's clock at which it was seen (simulated time for lockstep
    rigs, `time.monotonic()` for real-time ones).
    """

    msg: Message
    t: float
    cycle: int | None = None


class RigConfig(BaseModel):
    """What a run configures on the firmware before arming, in SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    controller: str = Field(min_length=1, description="firmware controller name (ctl_name)")
    controller_id: int = Field(ge=0, lt=8)
    # (ctl_set_param index, value) in sending order (RIBTC's `set` first).
    params: tuple[tuple[int, float], ...] = ()
    lean_limit: float | None = Field(None, gt=0, le=LEAN_LIMIT_MAX, description="rad")
    theta_ref: float = Field(0.0, ge=-LEAN_REF_MAX, le=LEAN_REF_MAX, description="rad")
    x_ref: float = Field(0.0, ge=-POS_REF_MAX, le=POS_REF_MAX, description="m")

    @field_validator("params")
    @classmethod
    def _indices(cls, v: tuple[tuple[int, float], ...]) -> tuple[tuple[int, float], ...]:
        for i, (idx, val) in enumerate(v):
            if not 0 <= idx <= 255:
                raise ValueError(f"params.{i}: index {idx} is not in 0..255")
            if not math.isfinite(val):
                raise ValueError(f"params.{i}: value {val!r} is not finite")
        return v

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, *, lean_limit: float | None = None, controller: str | None = None
    ) -> RigConfig:
        """The scenario's controller (or `controller`, with the scenario's parameters
        only when it names the same law) and references at t = 0."""
        spec = scenario.controller
        if controller is not None and controller != spec.name:
            from hil.scenario import ControllerSpec

            spec = ControllerSpec(name=controller)
        return cls(
            controller=spec.name,
            controller_id=spec.id,
            params=tuple(spec.param_settings()),
            lean_limit=lean_limit if lean_limit is not None else spec.lean_limit,
            theta_ref=scenario.theta_ref(0.0),
            x_ref=scenario.x_ref(0.0),
        )

    def messages(self) -> list[tuple[Config, str]]:
        """The CONFIG messages in order (tokens assigned by the sender), each with what
        it sets, for error messages."""
        out = [
            (
                Config(0, ConfigOp.SELECT_CONTROLLER, self.controller_id),
                f"controller {self.controller!r}",
            )
        ]
        out += [
            (Config(0, ConfigOp.SET_PARAM, idx, val), f"{self.controller} param #{idx} = {val:g}")
            for idx, val in self.params
        ]
        if self.lean_limit is not None:
            out.append((Config(0, ConfigOp.SET_LEAN_LIMIT, 0, self.lean_limit), "lean_limit (rad)"))
        out.append((Config(0, ConfigOp.SET_LEAN_REF, 0, self.theta_ref), "theta_ref (rad)"))
        out.append((Config(0, ConfigOp.SET_POS_REF, 0, self.x_ref), "x_ref (m)"))
        return out


@dataclass
class RigLog:
    """Frames that arrived outside the exchange that expected them (kept for the trace meta)."""

    faults: list[tuple[float, Fault]] = field(default_factory=list)
    hellos: list[tuple[float, Hello]] = field(default_factory=list)


class Rig(ABC):
    """One firmware instance behind a link. Use as a context manager: `open()` on enter,
    `close()` on exit."""

    backend: ClassVar[Backend]
    mode: ClassVar[Mode]
    period_s: ClassVar[float] = 0.0015
    # How long a CONFIG may go unanswered (rig clock): 20 control periods.
    ack_timeout_s: ClassVar[float] = 0.030

    def __init__(self) -> None:
        self.hello: Hello | None = None
        self.log = RigLog()
        self._token = 0

    # -- what a back-end provides -----------------------------------------------------
    @abstractmethod
    def open(self) -> Hello:
        """Start/connect; returns the firmware's HELLO (requested if the boot one was lost)."""

    @abstractmethod
    def close(self) -> None:
        """Release everything; safe to call twice and after a failure."""

    @abstractmethod
    def send(self, data: bytes) -> None:
        """Queue bytes to the firmware (lockstep: they enter at the next `wait`)."""

    @abstractmethod
    def wait(self, seconds: float) -> list[Received]:
        """Let `seconds` pass on the rig's clock; the frames that arrived meanwhile.
        Raises RigError when the rig is dead."""

    @property
    def build_id(self) -> str | None:
        return self.hello.build_id if self.hello is not None else None

    def describe(self) -> dict[str, object]:
        """Facts for the trace meta (back-end specific additions welcome)."""
        return {"backend": self.backend, "mode": self.mode, "build_id": self.build_id}

    # -- CONFIG with ACK checking (shared) -------------------------------------------
    def _next_token(self) -> int:
        self._token = (self._token + 1) & 0xFF
        return self._token

    def _note(self, r: Received) -> None:
        if isinstance(r.msg, Fault):
            self.log.faults.append((r.t, r.msg))
        elif isinstance(r.msg, Hello):
            self.log.hellos.append((r.t, r.msg))
            self.hello = r.msg

    def request(self, cfg: Config, what: str = "") -> Ack:
        """Send one CONFIG and wait for its ACK; NAK → ConfigRejectedError, silence → RigError."""
        token = self._next_token()
        msg = Config(token, cfg.op, cfg.index, cfg.value)
        self.send(encode(msg))
        waited = 0.0
        step = self.period_s
        while waited < self.ack_timeout_s:
            for r in self.wait(step):
                self._note(r)
                m = r.msg
                if isinstance(m, Ack) and m.token == token:
                    if m.op != msg.op:
                        raise RigError(
                            f"{what or _op_name(msg.op)}: ACK token {token} for op {m.op}"
                        )
                    if not m.ok:
                        name = what or _op_name(msg.op)
                        raise ConfigRejectedError(msg.op, msg.index, m.err, name)
                    return m
            waited += step
        raise RigError(
            f"{what or _op_name(msg.op)}: no ACK for CONFIG {_op_name(msg.op)} within "
            f"{self.ack_timeout_s * 1e3:.0f} ms"
        )

    def configure(self, cfg: RigConfig) -> list[Ack]:
        """Disarm, then every CONFIG of `cfg` in order, each acknowledged."""
        acks = [self.request(Config(0, ConfigOp.DISARM), "disarm before configuring")]
        for c, what in cfg.messages():
            acks.append(self.request(c, what))
        return acks

    def arm(self) -> Ack:
        return self.request(Config(0, ConfigOp.ARM), "arm")

    def disarm(self) -> Ack:
        return self.request(Config(0, ConfigOp.DISARM), "disarm")

    def request_hello(self) -> Hello:
        before = len(self.log.hellos)
        self.request(Config(0, ConfigOp.REQUEST_HELLO), "request HELLO")
        for r in self.wait(self.period_s * 4):
            self._note(r)
        if len(self.log.hellos) == before or self.hello is None:
            raise RigError("request HELLO: ACK came but no HELLO followed")
        return self.hello

    def __enter__(self) -> Rig:
        self.open()
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


@dataclass(frozen=True, slots=True)
class PeriodIO:
    """What one lockstep control period returned.

    `received`: frames whose last byte left during the period, in order.
    `sensor_cycle`: firmware cycle at which the SENSOR frame's first byte started in
    (None when the back-end has no firmware clock or nothing was sent).
    `rx_dropped`: cumulative bytes the chip's UART lost (overruns), if known.
    `pwm`: (flywheel, drive) signed compare values read from the chip's registers at
    the end of the period, if the back-end can read them.
    """

    received: list[Received]
    sensor_cycle: int | None = None
    rx_dropped: int | None = None
    pwm: tuple[int, int] | None = None


class LockstepRig(Rig):
    """A rig on a simulated clock: the loop drives it one control period at a time."""

    mode: ClassVar[Mode] = "lockstep"
    # True when the back-end has a firmware cycle clock (stamps, compute cycles).
    has_firmware_clock: ClassVar[bool] = False

    @abstractmethod
    def period(self, frames: Sequence[bytes]) -> PeriodIO:
        """One control period (1.5 ms of simulated time): deliver `frames` (in order, from
        the period's start, back to back at line rate), run the firmware, collect."""

    _held: list[bytes] | None = None

    def submit(self, frames: Sequence[bytes]) -> None:
        """`period` in two halves, so the host can work while the rig runs: start the
        period; `collect` returns its `PeriodIO`. One period outstanding at most. A
        back-end whose firmware runs elsewhere (the virtual Mega's harness process)
        overrides both; the default holds the frames and runs `period` in `collect`."""
        if self._held is not None:
            raise RigError(f"{self.backend}: a period is already submitted")
        self._held = list(frames)

    def collect(self) -> PeriodIO:
        frames, self._held = self._held, None
        if frames is None:
            raise RigError(f"{self.backend}: collect() with no period submitted")
        return self.period(frames)

    def prime(self, sample: Sensor) -> None:
        """Deliver the run's first SENSOR sample before arming (so the firmware never
        steps on a sample that is not the plant's), and align the period boundaries to
        the firmware's own tick where the back-end has one. Default: deliver it."""
        self.send(encode(sample))
        for r in self.wait(self.period_s):
            self._note(r)
