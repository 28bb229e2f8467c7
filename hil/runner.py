"""One scenario, one run: `run_scenario(...)` → `hil.report.RunRecord`.

Builds the plant from the scenario, opens the back-end, configures the firmware
(controller, parameters, references: CONFIG with every ACK checked), arms, runs the
loop of the mode (lockstep here, real time in `hil.loop.realtime`), computes the
metrics, judges the criteria and saves the trace (`trace.npz` + `run.json`) and plots
under `out_dir/<run_id>/`.

Infrastructure failures — a harness that dies or hangs, a port that vanishes, a NAKed
CONFIG, a firmware reset mid-run — make the outcome `error` with the reason; the ticks
run so far are still saved. A controller that lets the robot fall is `failed`, never
`error`.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import platform
import secrets
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hil.backends import make_rig
from hil.backends.base import LockstepRig, Rig, RigConfig, RigError
from hil.criteria import RunContext, evaluate
from hil.loop.common import FaultInjection
from hil.metrics import compute_metrics
from hil.report import RunRecord, plot_run
from hil.scenario import Scenario, load_scenario
from hil.trace import Trace, TraceBuilder

Progress = Callable[[int, int], None]
_PACKAGES = ("bicycle-hil", "numpy", "pydantic", "pyserial", "cobs", "matplotlib")


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _with_controller(scenario: Scenario, controller: str | None) -> Scenario:
    if controller is None or controller == scenario.controller.name:
        return scenario
    data = scenario.to_data()
    # The scenario's parameters belong to its own law; another law starts from defaults.
    data["controller"] = {"name": controller}
    return Scenario.from_data(data, source=f"{scenario.name} with controller {controller}")


def _events_meta(scenario: Scenario) -> list[dict[str, Any]]:
    return [{**ev.model_dump(mode="json"), "t_start": ev.start} for ev in scenario.events]


def make_run_id(scenario: Scenario, backend: str, mode: str) -> str:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
    return (
        f"{scenario.name}_{scenario.controller.name}_{backend}_{mode}_s{scenario.seed}"
        f"_{stamp}_{secrets.token_hex(2)}"
    )


def run_scenario(
    scenario: Scenario | str | Path,
    *,
    backend: str = "native",
    mode: str = "lockstep",
    port: str | None = None,
    out_dir: str | Path,
    progress: Progress | None = None,
    controller: str | None = None,
    seed: int | None = None,
    overrides: tuple[str, ...] = (),
    fault_injection: FaultInjection | None = None,
    firmware: str | Path | None = None,
    rig_options: dict[str, Any] | None = None,
    plots: bool = True,
    on_rig: Callable[[Rig], None] | None = None,
) -> RunRecord:
    """Run one scenario on one back-end; see the module docstring.

    `scenario`: a `Scenario`, a file or a built-in name (with `overrides`, `--set`
    style). `controller`/`seed` override the scenario's. `on_rig` is called with the
    opened rig before the run (tests use it to reach the harness).
    """
    wall0 = time.monotonic()
    sc, run_id, run_dir, meta, cfg = _prepare(
        scenario, backend, mode, controller, seed, overrides, fault_injection, out_dir
    )
    error: str | None = None
    trace: Trace | None = None
    rig: Rig | None = None
    try:
        rig = make_rig(backend, mode, port=port, firmware=firmware, **(rig_options or {}))
        rig.open()
        meta["build_id"] = rig.build_id
        rig.configure(cfg)
        if on_rig is not None:
            on_rig(rig)
        plant = sc.make_plant()
        if isinstance(rig, LockstepRig):
            from hil.loop.lockstep import run_lockstep

            res = run_lockstep(
                rig,
                plant,
                sc.ticks,
                theta_ref=sc.theta_ref,
                x_ref=sc.x_ref if sc.moving else None,
                injection=fault_injection,
                progress=progress,
            )
            error = res.error
            meta["loop"] = res.meta
            trace = res.builder.build()
        else:
            from hil.loop.realtime import RealtimeOptions, run_realtime

            rres = run_realtime(
                rig,
                sc,
                plant=plant,
                options=RealtimeOptions(faults=fault_injection),
                progress=progress,
            )
            error = rres.error
            meta["loop"] = {**rres.meta, "stopped": rres.stopped, "firmware_faults": rres.faults}
            trace = rres.trace
        meta["rig"] = rig.describe()
    except (RigError, OSError) as e:
        error = str(e) or type(e).__name__
    finally:
        if rig is not None:
            try:
                rig.close()
            except (RigError, OSError) as e:  # already broken: the first reason stands
                error = error or f"closing the rig: {e}"
    return _finish(sc, backend, mode, run_id, run_dir, meta, trace, error, plots, wall0)


def _prepare(
    scenario: Scenario | str | Path,
    backend: str,
    mode: str,
    controller: str | None,
    seed: int | None,
    overrides: tuple[str, ...],
    fault_injection: FaultInjection | None,
    out_dir: str | Path,
) -> tuple[Scenario, str, Path, dict[str, Any], RigConfig]:
    """The scenario as run, its id and directory, the meta known before the run."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, overrides)
    if isinstance(scenario, Scenario) and overrides:
        sc = sc.with_overrides(list(overrides))
    sc = _with_controller(sc, controller)
    if seed is not None:
        sc = sc.with_overrides([f"seed={int(seed)}"])
    run_id = make_run_id(sc, backend, mode)
    run_dir = Path(out_dir) / run_id
    meta: dict[str, Any] = {
        "run_id": run_id,
        "scenario": sc.to_data(),
        "scenario_name": sc.name,
        "controller": sc.controller.name,
        "seed": sc.seed,
        "backend": backend,
        "mode": mode,
        "packages": package_versions(),
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "events": _events_meta(sc),
        "fault_injection": (fault_injection or FaultInjection()).model_dump(mode="json"),
    }
    cfg = RigConfig.from_scenario(sc)
    meta["rig_config"] = cfg.model_dump(mode="json")
    return sc, run_id, run_dir, meta, cfg


def _finish(
    sc: Scenario,
    backend: str,
    mode: str,
    run_id: str,
    run_dir: Path,
    meta: dict[str, Any],
    trace: Trace | None,
    error: str | None,
    plots: bool,
    wall0: float,
) -> RunRecord:
    """Metrics, verdict, trace and plots on disk: the record of a finished run."""
    if trace is None:
        trace = TraceBuilder(capacity=1).build()
    if error is not None:
        meta["error"] = error

    metrics = compute_metrics(trace, sc.metric_settings())
    verdict = evaluate(sc.criteria, metrics, RunContext(backend=backend, mode=mode, error=error))  # type: ignore[arg-type]
    meta["verdict"] = verdict.model_dump(mode="json")
    meta["metrics"] = metrics
    meta["wall_time_s"] = time.monotonic() - wall0
    trace = Trace(trace.columns, {**trace.meta, **meta})
    trace.save(run_dir)
    plot_files: list[Path] = []
    if plots and len(trace):
        plot_files = plot_run(
            trace,
            run_dir,
            title=f"{sc.name} · {sc.controller.name} · {backend}/{mode} · {verdict.outcome}",
            settings=sc.metric_settings(),
            criteria=sc.criteria,
        )
    return RunRecord(
        run_id=run_id,
        scenario=sc.name,
        controller=sc.controller.name,
        backend=backend,  # type: ignore[arg-type]
        mode=mode,  # type: ignore[arg-type]
        seed=sc.seed,
        params=dict(sc.controller.params),
        verdict=verdict,
        metrics=metrics,
        trace_dir=run_dir,
        plots=plot_files,
        wall_time_s=time.monotonic() - wall0,
    )


# Bytes of trace a batch may hold at once: its runs' columns fill in memory together
# (then briefly twice, as the finished traces are copied out).
_BATCH_TRACE_BYTES = 512 << 20
_ROW_BYTES = 20 * 8  # the per-run columns of a tick (hil.loop.lockstep_batch)
# Below this many runs a batch is no faster than its runs one by one (the batch plant's
# numpy cost per tick is ~0.4 ms whatever N; a single run's whole tick is ~35 µs).
NATIVE_MIN_BATCH = 16


def run_native_batch(
    scenarios: Sequence[Scenario | str | Path],
    out_dirs: Sequence[str | Path],
    *,
    fault_injections: Sequence[FaultInjection | None] | None = None,
    library: str | Path | None = None,
    plots: bool = True,
    max_batch: int = 512,
    min_batch: int | None = None,
    progress: Progress | None = None,
) -> list[RunRecord]:
    """`run_scenario(scenarios[j], backend="native", out_dir=out_dirs[j], ...)` for every
    j, the lockstep loops batched (`hil.loop.lockstep_batch`: one loop for runs sharing
    plant variant, dt and substeps, at most `max_batch` at once; a group of fewer than
    `min_batch` (default NATIVE_MIN_BATCH) runs one by one, which is faster there).
    Each run's trace, metrics and verdict are those of its single run; records come
    back in input order. `progress(done, total)` counts finished runs."""
    from hil.loop.lockstep_batch import NativeBatch, batch_plant, run_lockstep_batch

    n = len(scenarios)
    if len(out_dirs) != n:
        raise ValueError(f"out_dirs: {len(out_dirs)} for {n} scenarios")
    injs = list(fault_injections) if fault_injections is not None else [None] * n
    preps = [
        _prepare(s, "native", "lockstep", None, None, (), injs[j], out_dirs[j])
        for j, s in enumerate(scenarios)
    ]
    groups: dict[tuple[Any, ...], list[int]] = {}
    for j, (sc, *_) in enumerate(preps):
        p = sc.plant_params()
        groups.setdefault((sc.plant.variant, p.dt, p.substeps), []).append(j)
    chunks: list[list[int]] = []
    for idx in groups.values():
        # As few batches as the size and memory bounds allow, of even sizes (a tail of
        # a few runs would lose the batch's speed).
        ticks = max(preps[j][0].ticks for j in idx)
        most = max(1, min(max_batch, _BATCH_TRACE_BYTES // max(ticks * _ROW_BYTES, 1)))
        parts = -(-len(idx) // most)
        size = -(-len(idx) // parts)
        chunks += [idx[i : i + size] for i in range(0, len(idx), size)]

    least = NATIVE_MIN_BATCH if min_batch is None else min_batch
    out: dict[int, RunRecord] = {}
    for chunk in chunks:
        if len(chunk) < least:
            for j in chunk:
                out[j] = run_scenario(
                    preps[j][0],
                    backend="native",
                    out_dir=out_dirs[j],
                    fault_injection=injs[j],
                    rig_options={"library": library} if library is not None else None,
                    plots=plots,
                )
                if progress is not None:
                    progress(len(out), n)
            continue
        wall0 = time.monotonic()
        errors: dict[int, str | None] = dict.fromkeys(chunk)
        traces: dict[int, Trace | None] = dict.fromkeys(chunk)
        try:
            with NativeBatch(len(chunk), library) as b:
                active = []
                for rig, j in zip(b.rigs, chunk, strict=True):
                    sc, _, _, meta, cfg = preps[j]
                    meta["build_id"] = rig.build_id
                    try:
                        rig.configure(cfg)
                        active.append(True)
                    except (RigError, OSError) as e:
                        errors[j] = str(e) or type(e).__name__
                        active.append(False)
                scs = [preps[j][0] for j in chunk]
                results = run_lockstep_batch(
                    b,
                    batch_plant(scs),
                    [sc.ticks for sc in scs],
                    theta_ref=[sc.reference.lean for sc in scs],
                    x_ref=[sc.x_ref if sc.moving else None for sc in scs],
                    injection=[injs[j] for j in chunk],
                    active=active,
                )
                for rig, j, res, ok in zip(b.rigs, chunk, results, active, strict=True):
                    if not ok:
                        continue
                    meta = preps[j][3]
                    errors[j] = res.error
                    meta["loop"] = res.meta
                    traces[j] = res.builder.build()
                    meta["rig"] = rig.describe()
        except (RigError, OSError) as e:
            for j in chunk:
                if traces[j] is None and errors[j] is None:
                    errors[j] = str(e) or type(e).__name__
        for j in chunk:
            sc, run_id, run_dir, meta, _ = preps[j]
            out[j] = _finish(
                sc, "native", "lockstep", run_id, run_dir, meta, traces[j], errors[j], plots, wall0
            )
            if progress is not None:
                progress(len(out), n)
    return [out[j] for j in range(n)]
