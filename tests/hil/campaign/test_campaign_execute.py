import json

from hil.campaign import ResultStore, exit_code, expand, load_campaign
from hil.campaign.execute import error_record, summary_table
from hil.criteria import Criterion, RunContext, evaluate
from hil.report import RunRecord

CTX = RunContext(backend="native", mode="lockstep")
CRIT = [Criterion.equals("fell", False), Criterion.at_most("lean_rmse_deg", 0.5, "deg")]


def record(rid: str, metrics: dict, ctx: RunContext = CTX) -> RunRecord:
    return RunRecord(
        run_id=rid,
        scenario="balance",
        controller="pid",
        backend=ctx.backend,
        mode=ctx.mode,
        seed=1,
        verdict=evaluate(CRIT, metrics, ctx),
        metrics=metrics,
    )


GOOD = {"fell": False, "lean_rmse_deg": 0.3}
BAD = {"fell": True, "lean_rmse_deg": 3.0}


def test_exit_codes():
    ok = record("a", GOOD)
    failed = record("b", BAD)
    broken = record("c", {}, RunContext(backend="native", mode="lockstep", error="timeout"))
    aborted = record("d", GOOD, RunContext(backend="native", mode="lockstep", aborted="user"))
    assert exit_code([ok, ok]) == 0
    assert exit_code([ok, failed]) == 1
    assert exit_code([ok, failed, broken]) == 2
    assert exit_code([aborted]) == 2
    assert exit_code([]) == 0


def test_error_record_keeps_identity_and_reason():
    spec = expand(load_campaign("paper"))[3]
    rec = error_record(spec, "native", "lockstep", "RuntimeError: boom")
    assert rec.run_id == spec.run_id and rec.seed == spec.seed
    assert rec.outcome.value == "error"
    assert rec.verdict.reasons[0] == "run error: RuntimeError: boom"


def test_store_writes_each_run_as_it_lands(tmp_path):
    store = ResultStore(tmp_path)
    store.add(record("a", GOOD))
    lines = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["run_id"] == "a"
    store.add(record("b", BAD))
    lines = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert [json.loads(x)["verdict"]["outcome"] for x in lines] == ["passed", "failed"]
    back = RunRecord.model_validate_json((tmp_path / "runs" / "b" / "record.json").read_text())
    assert back.outcome.value == "failed"
    table = summary_table([record("a", GOOD), record("b", BAD)])
    assert "fell = true" in table and "total: passed 1, failed 1" in table


def test_native_lockstep_campaign_runs_batched_each_run_as_its_single_run(tmp_path, monkeypatch):
    # run_specs batches native lockstep runs (hil.loop.lockstep_batch); a custom runner
    # takes the one-run-at-a-time path. Same records, same traces, same order.
    import hil.loop.lockstep_batch as lb
    import hil.runner
    from hil.campaign.execute import run_specs
    from hil.runner import run_scenario
    from hil.trace import Trace

    batches: list[int] = []
    real = lb.run_lockstep_batch

    def counting(batch, *a, **kw):  # type: ignore[no-untyped-def]
        batches.append(batch.n)
        return real(batch, *a, **kw)

    monkeypatch.setattr(lb, "run_lockstep_batch", counting)
    monkeypatch.setattr(hil.runner, "NATIVE_MIN_BATCH", 2)  # 15 runs: batch them anyway

    cap = ["duration=1", "lateral_disturbance:events.0.start=0.5"]
    specs = expand(load_campaign("paper", [f"set={json.dumps(cap)}"]))

    def single(scenario, **kw):  # type: ignore[no-untyped-def]
        return run_scenario(scenario, **kw)

    got = {}
    for name, runner in (("batched", None), ("single", single)):
        store = ResultStore(tmp_path / name)
        recs = run_specs(specs, store, backend="native", mode="lockstep", runner=runner)
        lines = (tmp_path / name / "runs.jsonl").read_text().splitlines()
        assert [json.loads(ln)["run_id"] for ln in lines] == [s.run_id for s in specs]
        got[name] = recs
    assert sum(batches) == len(specs) and min(batches) >= 2, batches
    for a, b in zip(got["batched"], got["single"], strict=True):
        assert (a.run_id, a.outcome, a.verdict.reasons) == (b.run_id, b.outcome, b.verdict.reasons)
        assert a.metrics == b.metrics
        assert a.trace_dir is not None and b.trace_dir is not None
        ta, tb = Trace.load(a.trace_dir), Trace.load(b.trace_dir)
        assert ta.digest() == tb.digest() and len(ta) > 0
        assert ta.meta["loop"] == tb.meta["loop"]
