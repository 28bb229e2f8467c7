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
