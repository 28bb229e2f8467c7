"""The lockstep loop for N `native` runs at once, each bit for bit its single run.

`run_lockstep` (hil.loop.lockstep) spends ~50 µs of Python per tick on one run. Here N
runs (different scenarios, seeds, parameters; one dt, one plant variant) share one
loop: a `BatchPlant` steps their plants as arrays, and ONE C call per tick
(`host_rig_period_batch`, firmware/runtime/host_shim.c) runs every rig's control
period — it encodes each SENSOR frame from the raw counts (the bytes
`hil.loop.common.sensor_frame` builds), feeds it through the firmware's `rt_rx`, runs
the period and decodes the usual lone ACTUATOR into arrays. The rest of the tick is
numpy over the N runs; only the unusual stays per run in Python: a run with fault
injection (its frame is built and damaged by its `Injector`, as in the single loop),
and a period that emitted anything but one ACTUATOR (FAULT, ACK, HELLO: its bytes go
through the run's own host decoder, handled as `run_lockstep` handles them).

Identity with the single loop (tests/hil/loop/test_lockstep_batch.py): the batch plant
calls libm's sin/tanh/exp over arrays (`exact_ops`; numpy's SIMD versions differ from
libm's in the last bit), the zero-order hold, the trace columns and the meta follow
`run_lockstep` rule for rule, so each run's trace digest and meta are those of the run
alone. A run that ends (its `ticks`, a fall with `stop_on_fall`, a firmware reset or
NAK) is masked out: its rig is disarmed and no longer stepped, its plant row is
ignored; the others go on undisturbed. Not here: the live telemetry ring (a batch has
no single run to show) and per-run progress (one callback for the batch).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.backends.base import RigError
from hil.backends.native import NativeRig, _Lib, load_library
from hil.controllers import library_path
from hil.loop.common import (
    PWM_MAX,
    SEQ_MOD,
    FaultInjection,
    Injector,
    LinkCounters,
    sensor_frame,
    timing_summary,
)
from hil.loop.lockstep import LoopResult, _fault_name, note_mid_run
from hil.protocol import SENSOR_X_REF_VALID, Actuator, Status
from hil.trace import COLUMNS, SPECS, TraceBuilder
from plant_emulator import BatchPlant, SensorReadings
from plant_emulator.core import ARRAY, _Ops

if TYPE_CHECKING:
    from hil.scenario import Scenario

Progress = Callable[[int, int], None]
RefFn = Callable[[float], float]

_RX_ERROR = int(Status.RX_ERROR)
# Columns the native back-end cannot measure: their fill value in every row.
_UNMEASURED = ("fw_cycles", "lateness", "rtt")
_FAST, _SLOW = 1, 2  # kind[j]: one ACTUATOR decoded in C / bytes left for the host decoder


def exact_ops(lib: _Lib | None = None) -> _Ops:
    """`core.ARRAY` with libm's sin/tanh/exp (through the host build): a `BatchPlant`
    on these follows each scalar `Plant` bit for bit."""
    lib = lib if lib is not None else load_library(library_path())
    fns = {}
    for name in ("sin", "tanh", "exp"):
        c_fn = lib.vec[name]
        if c_fn is None:
            raise RigError(
                f"native: {lib.path} lacks host_vec_{name}: rebuild it (make -C firmware host)"
            )
        fns[name] = _libm(c_fn, getattr(math, name))
    others = {n: getattr(ARRAY, n) for n in ARRAY.__slots__ if n not in fns}
    return _Ops(**others, **fns)


def _libm(c_fn: Any, scalar: Callable[[float], float]) -> Callable[[Any], Any]:
    # Buffers per length with their addresses cached: `ndarray.ctypes` costs more than
    # the libm loop itself at batch sizes.
    bufs: dict[int, tuple[np.ndarray, np.ndarray, int, int]] = {}

    def f(x: Any) -> Any:
        a = np.asarray(x, dtype=np.float64)
        if a.ndim == 0:
            return scalar(float(a))
        n = a.size
        b = bufs.get(n)
        if b is None:
            src, dst = np.empty(n), np.empty(n)
            b = bufs[n] = (src, dst, src.ctypes.data, dst.ctypes.data)
        src, dst, p_src, p_dst = b
        np.copyto(src, a.reshape(n))
        c_fn(p_src, p_dst, n)
        return dst.reshape(a.shape).copy()

    return f


class _BatchIO(ctypes.Structure):
    # host_batch_io_t, field for field.
    _fields_ = [
        (name, ctypes.c_void_p)
        for name in (
            "run",
            "enc",
            "flags",
            "incl",
            "gyro",
            "enc_raw",
            "fly",
            "x_ref",
            "kind",
            "a_seq",
            "a_status",
            "a_out_cycles",
            "a_lean",
            "a_drive",
            "a_cycles",
            "a_tau",
        )
    ]


_IO_DTYPES = {
    "run": np.uint8,
    "enc": np.uint8,
    "flags": np.uint8,
    "incl": np.int64,
    "gyro": np.int64,
    "enc_raw": np.int64,
    "fly": np.int64,
    "x_ref": np.float64,
    "kind": np.uint8,
    "a_seq": np.uint16,
    "a_status": np.uint16,
    "a_out_cycles": np.uint16,
    "a_lean": np.int16,
    "a_drive": np.int16,
    "a_cycles": np.uint32,
    "a_tau": np.float32,
}


class NativeBatch:
    """N `NativeRig`s whose runtime states lie in one buffer, stepped together by
    `period_batch`. Open, configure, prime, arm and disarm them one by one as usual
    (`rigs[j]`); use as a context manager to open and close them all."""

    def __init__(self, n: int, library: str | Path | None = None) -> None:
        if n < 1:
            raise ValueError(f"n={n} must be >= 1")
        self.n = n
        self.library = Path(library) if library is not None else library_path()
        lib = load_library(self.library)
        if lib.period_batch is None or lib.batch_io_size is None:
            raise RigError(
                f"native: {self.library} lacks host_rig_period_batch: rebuild it "
                "(make -C firmware host)"
            )
        if lib.batch_io_size() != ctypes.sizeof(_BatchIO):
            raise RigError("native: host_batch_io_t layout differs from hil.loop.lockstep_batch")
        self.lib = lib
        self.stride = lib.size()
        self._buf = ctypes.create_string_buffer(self.stride * n)
        self._base = ctypes.addressof(self._buf)
        self.rigs = [
            NativeRig(self.library, memory=ctypes.c_void_p(self._base + j * self.stride))
            for j in range(n)
        ]
        self.io = {k: np.zeros(n, dtype=t) for k, t in _IO_DTYPES.items()}
        self._cio = _BatchIO(**{k: a.ctypes.data for k, a in self.io.items()})

    def __enter__(self) -> NativeBatch:
        for r in self.rigs:
            r.open()
        return self

    def __exit__(self, *exc: object) -> None:
        for r in self.rigs:
            r.close()

    def period_batch(self, seq: int) -> None:
        """One control period for every rig with io["run"] set (host_shim.c)."""
        self.lib.period_batch(self._base, self.stride, self.n, seq, ctypes.byref(self._cio))


def batch_plant(scenarios: Sequence[Scenario], ops: _Ops | None = None) -> BatchPlant:
    """The scenarios' plants as one `BatchPlant`, each at its scenario's initial state
    (as `Scenario.make_plant`); libm-exact unless `ops` says otherwise."""
    variants = {s.plant.variant for s in scenarios}
    if len(variants) != 1:
        raise ValueError(f"one plant variant per batch, got {sorted(variants)}")
    plant = BatchPlant(
        len(scenarios),
        [s.plant_params() for s in scenarios],
        [s.sensor_profile() for s in scenarios],
        [s.seed for s in scenarios],
        variant=variants.pop(),
        events=[list(s.events) for s in scenarios],
        ops=ops if ops is not None else exact_ops(),
    )
    ini = [s.initial for s in scenarios]
    plant.reset(
        theta0=np.array([i.theta for i in ini]),
        theta_dot0=np.array([i.theta_dot for i in ini]),
        phi_dot0=np.array([i.phi_dot for i in ini]),
        x0=np.array([i.x for i in ini]),
    )
    return plant


@dataclass
class _Run:
    """One run's per-run state: what `run_lockstep` keeps in locals."""

    rig: NativeRig
    ticks: int
    x_ref: RefFn | None
    theta_ref: RefFn | None  # None: constant, already in the batch's array
    inj: Injector
    link: LinkCounters
    res: LoopResult
    faults: list[dict[str, Any]]
    k0: int = 0  # rig periods before the loop
    n: int = 0  # trace rows
    stopped: str = "duration"


def _readings(rd: Any, j: int) -> SensorReadings:
    return SensorReadings(
        int(rd.incl_raw[j]), int(rd.gyro_raw[j]), int(rd.enc_raw[j]), int(rd.flywheel_enc_raw[j])
    )


def run_lockstep_batch(
    batch: NativeBatch,
    plant: BatchPlant,
    ticks: int | Sequence[int],
    *,
    theta_ref: Sequence[float | RefFn] | None = None,
    x_ref: Sequence[RefFn | None] | None = None,
    injection: Sequence[FaultInjection | None] | None = None,
    progress: Progress | None = None,
    progress_every: int = 64,
    arm: bool = True,
    stop_on_fall: bool = True,
    active: Sequence[bool] | None = None,
) -> list[LoopResult]:
    """`run_lockstep` for run j = (batch.rigs[j], plant scenario j, ticks[j],
    theta_ref[j], x_ref[j], injection[j]) for every j, in one loop; the rigs are open
    and configured, the plant at its initial states. `theta_ref[j]` may be a constant
    (no call per tick). `active[j]` False: rig j is left alone (e.g. its CONFIG failed)
    and its result is empty. Returns one `LoopResult` per run, in order."""
    n = batch.n
    if plant.n != n:
        raise ValueError(f"plant has {plant.n} scenarios for {n} rigs")
    tks = [ticks] * n if isinstance(ticks, int) else [int(t) for t in ticks]
    if len(tks) != n or any(t < 0 for t in tks):
        raise ValueError(f"ticks: want {n} values >= 0, got {ticks!r}")
    trefs: Sequence[float | RefFn] = theta_ref if theta_ref is not None else [0.0] * n
    xrefs: Sequence[RefFn | None] = x_ref if x_ref is not None else [None] * n
    injs: Sequence[FaultInjection | None] = injection if injection is not None else [None] * n
    if not (len(trefs) == len(xrefs) == len(injs) == n):
        raise ValueError("theta_ref, x_ref and injection need one entry per run")

    lib, io = batch.lib, batch.io
    dt = plant.dt
    runs: list[_Run] = []
    tr_const = np.zeros(n)
    for j, rig in enumerate(batch.rigs):
        tr = trefs[j]
        if not callable(tr):
            tr_const[j] = float(tr)
        link = LinkCounters()
        link.decoder = rig.decoder
        runs.append(
            _Run(
                rig=rig,
                ticks=tks[j],
                x_ref=xrefs[j],
                theta_ref=tr if callable(tr) else None,
                inj=Injector(injs[j]),
                link=link,
                res=LoopResult(TraceBuilder(capacity=1)),  # filled at the end
                faults=[],
            )
        )

    # Before the loop, run by run, exactly as run_lockstep.
    first = plant.sensor_readings()
    t0 = plant.t
    alive = np.zeros(n, dtype=bool)
    act = [True] * n if active is None else [bool(a) for a in active]
    if len(act) != n:
        raise ValueError("active needs one entry per run")
    for j, r in enumerate(runs):
        if not act[j]:
            continue
        try:
            msg0, _ = sensor_frame(0, _readings(first, j), None if r.x_ref is None else r.x_ref(t0))
            r.rig.prime(msg0)
            if arm:
                r.rig.arm()
        except RigError as e:
            r.res.error = f"before the run: {e}"
            r.res.meta = {"link": r.link.summary(), "fault_injection": r.inj.summary()}
            continue
        if r.rig._pending:  # queued bytes enter before the tick's frame, as in _run_period
            lib.rx(r.rig._mem, bytes(r.rig._pending), len(r.rig._pending))
            r.rig._pending.clear()
        r.k0 = r.rig._k
        alive[j] = r.ticks > 0
    done = [j for j in range(n) if not alive[j]]

    ntk = max(tks, default=0)
    # Tick-major (ticks, runs) columns, written whole each tick (rows a run never
    # reached are never read); the same-for-all columns are one (ticks,) array each.
    nrow = max(ntk, 1)
    common = {
        "t": np.arange(nrow) * dt,
        "seq": (np.arange(nrow, dtype=np.int64) + 1) % SEQ_MOD,
        **{name: np.full(nrow, SPECS[name].fill, SPECS[name].dtype) for name in _UNMEASURED},
    }
    cols = {c.name: np.empty((nrow, n), dtype=c.dtype) for c in COLUMNS if c.name not in common}
    has_x = np.array([r.x_ref is not None for r in runs])
    io["flags"][:] = np.where(has_x, SENSOR_X_REF_VALID, 0)
    inj_runs = [j for j, r in enumerate(runs) if r.inj.spec.active]
    xref_runs = [j for j in range(n) if has_x[j]]
    tref_runs = [j for j in range(n) if runs[j].theta_ref is not None]
    io["enc"][:] = 1
    io["enc"][inj_runs] = 0
    xr = np.zeros(n)
    tr_arr = tr_const.copy()
    hold_lean = np.zeros(n)
    hold_drive = np.zeros(n)
    hold_tau = np.zeros(n)
    slow_total = np.zeros(n, dtype=np.int64)  # link.total from the host decoder's side
    fast_rx = np.zeros(n, dtype=np.int64)  # ACTUATORs decoded in C flagging RX_ERROR
    fast_frames = np.zeros(n, dtype=np.int64)  # ... all of them: the host decoder's frames
    paper = plant.variant == "paper"

    tks_arr = np.array(tks, dtype=np.int64)

    def finish(j: int, stopped: str, k: int) -> None:
        r = runs[j]
        r.stopped = stopped
        if stopped == "error":
            r.n = k  # the failing tick has no row
        r.rig._k = r.k0 + r.n + (1 if stopped == "error" else 0)
        alive[j] = False
        done.append(j)

    for k in range(ntk):
        if not alive.any():
            break
        live = alive.copy()
        io["run"][:] = live
        start = plant.state
        rd = plant.sensor_readings()
        t = start.t
        seq = (k + 1) % SEQ_MOD
        for j in tref_runs:
            if live[j]:
                fn = runs[j].theta_ref
                assert fn is not None
                tr_arr[j] = fn(t)
        for j in xref_runs:
            if live[j]:
                fn = runs[j].x_ref
                assert fn is not None
                xr[j] = fn(t)
        io["incl"][:] = rd.incl_raw
        io["gyro"][:] = rd.gyro_raw
        io["enc_raw"][:] = rd.enc_raw
        io["fly"][:] = rd.flywheel_enc_raw
        io["x_ref"][:] = xr
        for j in inj_runs:
            if live[j]:
                r = runs[j]
                _, frame = sensor_frame(seq, _readings(rd, j), xr[j] if has_x[j] else None)
                wire = r.inj.apply(k, frame)
                if wire is not None:
                    lib.rx(r.rig._mem, wire, len(wire))
        batch.period_batch(seq)

        kind = io["kind"]
        fast = live & (kind == _FAST)
        got = fast.copy()  # runs that received >= 1 ACTUATOR this tick
        answered = fast & (io["a_seq"] == seq)
        status = np.where(fast, io["a_status"], 0).astype(np.int64)
        new_lean = io["a_lean"].astype(np.int64)
        new_drive = io["a_drive"].astype(np.int64)
        new_tau = io["a_tau"].astype(np.float64)
        fast_rx += fast & ((io["a_status"] & _RX_ERROR) != 0)
        fast_frames += fast
        errored: list[tuple[int, str]] = []
        for j in np.flatnonzero(live & (kind == _SLOW)):
            r = runs[j]
            r.rig._k = r.k0 + k + 1
            last: Actuator | None = None
            answer = False
            try:
                for rcv in r.rig._collect():
                    m = rcv.msg
                    if isinstance(m, Actuator):
                        r.link.note_actuator(m)
                        last = m
                        if m.seq == seq:
                            answer = True
                    else:
                        note_mid_run(m, k, t, r.faults)
            except RigError as e:
                errored.append((j, f"tick {k} (t = {k * dt:.4f} s): {e}"))
                continue
            slow_total[j] = r.link.total
            if last is not None:
                got[j] = True
                answered[j] = answer
                status[j] = last.status
                new_lean[j], new_drive[j], new_tau[j] = last.duty_lean, last.duty_drive, last.tau
        for j, msg in errored:
            runs[j].res.error = msg
            live[j] = False
            finish(j, "error", k)

        duty_lean, duty_drive = hold_lean.copy(), hold_drive.copy()
        if paper:
            end = plant.step_torque(hold_tau, hold_drive)
        else:
            end = plant.step(hold_lean, hold_drive)
        hold_lean = np.where(got, np.clip(new_lean, -PWM_MAX, PWM_MAX) / PWM_MAX, hold_lean)
        hold_drive = np.where(got, np.clip(new_drive, -PWM_MAX, PWM_MAX) / PWM_MAX, hold_drive)
        hold_tau = np.where(got, new_tau, hold_tau)

        assert t == common["t"][k]  # k·dt, as the plant's clock
        row = {
            "theta": start.theta,
            "theta_dot": start.theta_dot,
            "phi_dot": start.phi_dot,
            "x": start.x,
            "x_dot": start.x_dot,
            "i_motor": end.i_motor,
            "tau_wheel": end.tau_wheel,
            "theta_ref": tr_arr,
            "x_ref": xr,
            "incl_raw": rd.incl_raw,
            "gyro_raw": rd.gyro_raw,
            "enc_raw": rd.enc_raw,
            "duty_lean": duty_lean,
            "duty_drive": duty_drive,
            "sat": end.sat,
            "fallen": end.fallen,
            "fw_status": status,
            "deadline_miss": ~answered,
            "bad_frames": slow_total + fast_rx,
            "event": end.event,
        }
        for name, v in row.items():
            cols[name][k] = v
        fell = live & end.fallen if stop_on_fall else np.zeros(n, dtype=bool)
        for j in np.flatnonzero(live & (fell | (tks_arr == k + 1))):
            runs[j].n = k + 1
            finish(j, "fallen" if fell[j] else "duration", k)
        if progress is not None and (k + 1) % progress_every == 0:
            progress(k + 1, ntk)

    results = []
    builders = TraceBuilder.split_columns(cols, [r.n for r in runs], common)
    del cols
    for j, r in enumerate(runs):
        results.append(r.res)
        if not act[j] or (r.res.error is not None and r.res.error.startswith("before the run")):
            continue
        r.res.builder = builders[j]
        r.link.fw_rx_error_reports += int(fast_rx[j])
        r.link.decoder.frames += int(fast_frames[j])
        _close_run(r)
    if progress is not None:
        progress(max((r.n for r in runs), default=0), ntk)
    return results


def _close_run(r: _Run) -> None:
    """Disarm and meta of a finished run, as run_lockstep ends."""
    res = r.res
    if res.error is None:
        try:
            r.rig.disarm()
        except RigError as e:
            res.error = f"after the run: {e}"
    res.meta = {
        "stopped": r.stopped,
        "link": r.link.summary(),
        "fault_injection": r.inj.summary(),
        "firmware_faults": r.faults,
        "rtt_s": timing_summary([]),
        "fw_cycles": timing_summary([]),
        "pwm_check": {"checked": 0, "mismatches": 0, "first_mismatch": None},
        "zoh_rule": "duty reported during tick k applies to tick k+1; tick 0 at duty 0",
        "rig_faults_outside_loop": [
            {"t": t, "code": _fault_name(f.code), "detail": f.detail} for t, f in r.rig.log.faults
        ],
    }
