"""The batched native lockstep loop: every run bit for bit its single run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.backends.base import RigConfig
from hil.backends.native import NativeRig
from hil.controllers import library_path
from hil.loop.common import FaultInjection
from hil.loop.lockstep import LoopResult, run_lockstep
from hil.loop.lockstep_batch import NativeBatch, batch_plant, exact_ops, run_lockstep_batch
from hil.protocol import Config, ConfigOp, encode
from hil.scenario import Scenario, load_scenario
from plant_emulator import BatchPlant, Plant

pytestmark = pytest.mark.skipif(not library_path().is_file(), reason="host build missing")


def _single(
    sc: Scenario,
    ticks: int,
    injection: FaultInjection | None = None,
    nak_at: int | None = None,
    stop_on_fall: bool = True,
) -> LoopResult:
    with NativeRig() as rig:
        rig.configure(RigConfig.from_scenario(sc))

        def progress(k: int, _n: int) -> None:
            if k == nak_at:
                rig.send(encode(Config(9, ConfigOp.SELECT_CONTROLLER, 0)))

        return run_lockstep(
            rig,
            sc.make_plant(),
            ticks,
            theta_ref=sc.theta_ref,
            x_ref=sc.x_ref if sc.moving else None,
            injection=injection,
            progress=progress if nak_at is not None else None,
            progress_every=1,
            stop_on_fall=stop_on_fall,
        )


def _batch(
    scs: list[Scenario],
    ticks: list[int],
    injections: list[FaultInjection | None] | None = None,
    nak: tuple[int, int] | None = None,
    stop_on_fall: bool = True,
) -> list[LoopResult]:
    with NativeBatch(len(scs)) as b:
        for rig, sc in zip(b.rigs, scs, strict=True):
            rig.configure(RigConfig.from_scenario(sc))

        def progress(k: int, _n: int) -> None:
            if nak is not None and k == nak[1]:
                frame = encode(Config(9, ConfigOp.SELECT_CONTROLLER, 0))
                b.lib.rx(b.rigs[nak[0]]._mem, frame, len(frame))

        return run_lockstep_batch(
            b,
            batch_plant(scs),
            ticks,
            theta_ref=[sc.reference.lean for sc in scs],
            x_ref=[sc.x_ref if sc.moving else None for sc in scs],
            injection=injections,
            progress=progress,
            progress_every=1,
            stop_on_fall=stop_on_fall,
        )


def _same(a: LoopResult, b: LoopResult) -> None:
    assert a.error == b.error
    assert len(a.builder) == len(b.builder)
    assert a.builder.build().digest() == b.builder.build().digest()
    assert a.meta == b.meta


def test_batch_runs_are_their_single_runs_bit_for_bit() -> None:
    # Events, a moving reference, other laws, link faults that make the firmware FAULT
    # (the per-run slow path), different seeds and lengths, in one batch.
    scs = [
        load_scenario("balance").with_overrides(["seed=1"]),
        load_scenario("balance").with_overrides(["seed=2"]),
        load_scenario("lateral_disturbance").with_overrides(["seed=3"]),
        load_scenario("moving_balance"),
        load_scenario("fault_gyro_stuck"),
        load_scenario("uncertainty_heavy").with_overrides(["seed=5"]),
        Scenario.from_data({**load_scenario("balance").to_data(), "controller": {"name": "fuzzy"}}),
        load_scenario("balance").with_overrides(["seed=6"]),
    ]
    ticks = [900, 700, 900, 900, 900, 800, 600, 900]
    injections: list[FaultInjection | None] = [None] * len(scs)
    injections[1] = FaultInjection(corrupt_rate=0.03, drop_rate=0.03, seed=4)
    injections[7] = FaultInjection(stop_from=300)  # sensor timeout: FAULT frames
    batch = _batch(scs, ticks, injections)
    for sc, n, inj, got in zip(scs, ticks, injections, batch, strict=True):
        _same(_single(sc, n, inj), got)
    assert batch[1].meta["link"]["fw_rx_error_reports"] > 0
    assert batch[7].meta["firmware_faults"], "the stopped stream raised no FAULT"
    assert len({r.builder.build().digest() for r in batch}) == len(scs)


def test_a_run_falling_early_does_not_disturb_the_others() -> None:
    falls = load_scenario("fault_incl_full_scale")
    others = [load_scenario("balance").with_overrides([f"seed={s}"]) for s in (7, 8)]
    with_fall = _batch([others[0], falls, others[1]], [3000, 3000, 3000])
    alone = _batch(others, [3000, 3000])
    assert with_fall[1].meta["stopped"] == "fallen" and len(with_fall[1].builder) < 3000
    _same(with_fall[1], _single(falls, 3000))
    for a, b in zip((with_fall[0], with_fall[2]), alone, strict=True):
        assert a.meta["stopped"] == "duration" and len(a.builder) == 3000
        _same(a, b)


def test_a_run_erroring_mid_run_is_masked_out_like_its_single_run() -> None:
    scs = [load_scenario("balance").with_overrides([f"seed={s}"]) for s in (1, 2, 3)]
    got = _batch(scs, [500, 500, 500], nak=(1, 200))
    _same(got[1], _single(scs[1], 500, nak_at=200))
    assert got[1].error is not None and "NAKed" in got[1].error
    assert got[1].meta["stopped"] == "error" and len(got[1].builder) == 200
    for j in (0, 2):
        _same(got[j], _single(scs[j], 500))


def test_paper_variant_batches() -> None:
    # The paper's plant takes the law's torque command: the hold carries tau.
    scs = [load_scenario(f"paper_sim_case{i}") for i in (1, 2, 3)]
    got = _batch(scs, [800, 800, 800], stop_on_fall=False)
    for sc, r in zip(scs, got, strict=True):
        _same(r, _single(sc, 800, stop_on_fall=False))


def test_one_variant_per_batch() -> None:
    with pytest.raises(ValueError, match="variant"):
        batch_plant([load_scenario("balance"), load_scenario("paper_sim_case1")])


def test_exact_ops_make_the_batch_plant_the_scalar_plant() -> None:
    # numpy's tanh is not libm's on every machine (AVX-512 builds differ in the last
    # bit); with exact_ops the batch plant reproduces each scalar plant to the bit.
    # Slow flywheel and drive: the friction tanh terms are off their saturation.
    seeds, n = [3, 4, 5], 600

    def u(k: int) -> tuple[float, float]:
        return 0.05 * math.sin(0.01 * k), 0.3 * math.sin(0.02 * k)

    scalar = []
    for s in seeds:
        p = Plant(sensors="rig-like", seed=s)
        p.reset(theta0=math.radians(2.0), phi_dot0=0.5)
        states = [p.step(*u(k)) for k in range(n)]
        scalar.append([(st.theta, st.phi_dot, st.x_dot) for st in states])
    b = BatchPlant(3, sensors="rig-like", seeds=seeds, ops=exact_ops())
    b.reset(theta0=math.radians(2.0), phi_dot0=0.5)
    rows = []
    for k in range(n):
        lean, drive = u(k)
        st = b.step(np.full(3, lean), drive)
        rows.append(np.stack([st.theta, st.phi_dot, st.x_dot]))
    assert np.array(rows).transpose(2, 0, 1).tobytes() == np.array(scalar).tobytes()


def test_hil_run_seeds_batches_native_runs_each_its_single_run(
    tmp_path, capsys, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    import json

    import hil.loop.lockstep_batch as lb
    import hil.runner
    from hil.cli import main
    from hil.runner import run_scenario
    from hil.trace import Trace

    batches: list[int] = []
    real = lb.run_lockstep_batch

    def counting(batch, *a, **kw):  # type: ignore[no-untyped-def]
        batches.append(batch.n)
        return real(batch, *a, **kw)

    monkeypatch.setattr(lb, "run_lockstep_batch", counting)
    monkeypatch.setattr(hil.runner, "NATIVE_MIN_BATCH", 2)

    out = str(tmp_path / "b")
    argv = ["run", "balance", "--backend", "native", "--seeds", "4-5,9", "--controller", "pid",
            "--set", "duration=0.5", "--no-plots", "--json", "--out", out]  # fmt: skip
    rc = main(argv)
    rows = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [r["seed"] for r in rows] == [4, 5, 9] and batches == [3]
    assert rc == max({"passed": 0, "failed": 1}[r["verdict"]] for r in rows)
    for r in rows:
        one = run_scenario(
            "balance",
            backend="native",
            controller="pid",
            seed=r["seed"],
            overrides=("duration=0.5",),
            out_dir=tmp_path / "s",
            plots=False,
        )
        assert one.metrics == r["metrics"]
        assert one.trace_dir is not None
        assert Trace.load(one.trace_dir).digest() == Trace.load(r["trace"]).digest()
