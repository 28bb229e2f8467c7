"""Campaigns end to end: real runs through the firmware, the real CLI, its files.

Durations are capped with `--set` to keep the suite fast; what is checked is that the
verdicts, `campaign.json`, the JUnit file and the HTML report agree run for run, and
that the exit status follows the worst outcome (0 passed, 1 failed, 2 error).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.backends import DEFAULT_ELF
from hil.backends.base import Rig
from hil.campaign import expand, load_campaign, run_campaign
from hil.cli import main
from hil.report import PAPER_TABLE1_RMSE_DEG, RunRecord
from hil.runner import run_scenario

needs_elf = pytest.mark.skipif(not DEFAULT_ELF.is_file(), reason="firmware ELF not built")
HIL = Path(sys.executable).with_name("hil")
PAPER_CONTROLLERS = ["pid", "fuzzy", "tsfuzzy", "elman", "ribtc"]
EXIT = {"passed": 0, "failed": 1, "error": 2, "aborted": 2}


def write_campaign(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def worst_exit(outcomes: list[str]) -> int:
    return max((EXIT[o] for o in outcomes), default=0)


def junit_cases(path: Path) -> dict[tuple[str, str], str]:
    """(classname, name) -> passed/failed/error/aborted, read back from the XML."""
    suite = ET.parse(path).getroot().find("testsuite")
    assert suite is not None
    out: dict[tuple[str, str], str] = {}
    for case in suite.findall("testcase"):
        kinds = [k for k in ("failure", "error", "skipped") if case.find(k) is not None]
        assert len(kinds) <= 1
        status = {"failure": "failed", "error": "error", "skipped": "aborted"}.get(
            kinds[0] if kinds else "", "passed"
        )
        key = (case.attrib["classname"], case.attrib["name"])
        assert key not in out, f"duplicate testcase {key}"
        out[key] = status
    return out


def records(out: Path, summary: dict[str, Any]) -> list[RunRecord]:
    return [
        RunRecord.model_validate_json((out / "runs" / r["run_id"] / "record.json").read_text())
        for r in summary["runs"]
    ]


# -- the paper campaign ---------------------------------------------------------------

CAP = ["duration=3", "lateral_disturbance:events.0.start=1.5"]


def test_paper_campaign_end_to_end_on_native(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "paper"
    extra = tmp_path / "ci" / "paper.xml"
    # 3 s runs; lateral_disturbance's push (at 11 s) moves to 1.5 s, for it alone.
    argv = ["campaign", "run", "paper", "--set", f"set={json.dumps(CAP)}", "--jobs", "2",
            "--out", str(out), "--junit", str(extra), "--json"]  # fmt: skip
    rc = main(argv)
    summary = json.loads(capsys.readouterr().out)
    assert (out / "index.html").is_file() and (out / "junit.xml").is_file()
    assert json.loads((out / "campaign.json").read_text()) == summary

    # Every run of the expansion, in order, judged (no run may break on native).
    specs = expand(load_campaign("paper", [f"set={json.dumps(CAP)}"]))
    assert [r["run_id"] for r in summary["runs"]] == [s.run_id for s in specs]
    outcomes = [r["outcome"] for r in summary["runs"]]
    assert set(outcomes) <= {"passed", "failed"}, summary["runs"]
    assert rc == summary["exit_code"] == worst_exit(outcomes)
    assert summary["counts"]["passed"] + summary["counts"]["failed"] == 15
    recs = records(out, summary)
    for rec, row in zip(recs, summary["runs"], strict=True):
        assert rec.outcome.value == row["outcome"] and rec.verdict.reasons == row["reasons"]
        assert rec.metrics["duration_s"] > 2.99 or rec.metrics["fell"]
        if rec.scenario == "lateral_disturbance":
            assert rec.metrics["events_count"] == 1  # the push happened inside the run
        assert not [r for r in rec.verdict.results if r.status == "missing"]
        assert rec.trace_dir is not None and (rec.trace_dir / "trace.npz").is_file()

    # JUnit: one testcase per run, failure/error exactly where the verdict says so.
    expected = {(r.scenario, r.case_name()): r.outcome.value for r in recs}
    for path in (out / "junit.xml", extra):
        assert junit_cases(path) == expected
        root = ET.parse(path).getroot()
        assert root.attrib["tests"] == "15"
        assert root.attrib["failures"] == str(summary["counts"]["failed"])
        assert root.attrib["errors"] == "0"
    for case in ET.parse(out / "junit.xml").getroot().iter("testcase"):
        failure = case.find("failure")
        if failure is not None:  # the message is the failing criteria, named
            rec = next(r for r in recs if (r.scenario, r.case_name()) == (
                case.attrib["classname"], case.attrib["name"]))  # fmt: skip
            assert failure.attrib["message"] == "; ".join(rec.verdict.reasons)

    # Table 1 beside the measured balance RMSE, all five controllers.
    html = (out / "index.html").read_text()
    head = html[html.index("Lean RMSE (deg, paper eq. 60)") :]
    header = head[head.index("<tr>") : head.index("</tr>")]
    assert [c for c in PAPER_CONTROLLERS if f"<th>{c}</th>" in header] == PAPER_CONTROLLERS
    balance_row = head[head.index("<td>balance</td>") :]
    balance_row = balance_row[: balance_row.index("</tr>")]
    for ctl in PAPER_CONTROLLERS:
        assert f"[{PAPER_TABLE1_RMSE_DEG[ctl]:.4g}]" in balance_row
        rmse = next(r for r in recs if r.scenario == "balance" and r.controller == ctl)
        assert f"{rmse.metrics['lean_rmse_deg']:.4g} (n=1)" in balance_row


# -- envelope -------------------------------------------------------------------------


def test_push_envelope_brackets_each_controller(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "env"
    argv = ["campaign", "run", "push_envelope", "--set", "controllers=[pid, ribtc]",
            "--set", 'set=["duration=3", "events.0.start=1"]', "--set", "envelope.max_runs=4",
            "--jobs", "2", "--out", str(out), "--json"]  # fmt: skip
    rc = main(argv)
    summary = json.loads(capsys.readouterr().out)
    envs = summary["envelopes"]
    assert [e["controller"] for e in envs] == ["pid", "ribtc"]
    by_id = {r.run_id: r for r in records(out, summary)}
    assert len(by_id) == len(summary["runs"]) == sum(e["runs"] for e in envs)
    for e in envs:
        assert e["status"] == "bracketed", e
        assert e["runs"] == len(e["probes"]) <= 4
        assert 0.0 <= e["survived_max"] < e["failed_min"] <= 60.0
        for p in e["probes"]:
            rec = by_id[p["run_id"]]
            assert rec.params["events.0.magnitude"] == p["value"]
            # survive: [fell, lean_max_abs_deg] — the probe's call is its run's criteria.
            judged = [r for r in rec.verdict.results if r.metric in ("fell", "lean_max_abs_deg")]
            assert p["survived"] == all(r.status == "pass" for r in judged)
        values = {p["value"]: p["survived"] for p in e["probes"]}
        assert values[e["survived_max"]] is True and values[e["failed_min"]] is False
    assert rc == worst_exit([r["outcome"] for r in summary["runs"]])
    html = (out / "index.html").read_text()
    assert '<section id="envelope">' in html and "events.0.magnitude (N*m)" in html


# -- exit codes through the real CLI --------------------------------------------------

TINY = {"scenarios": ["balance"], "controllers": ["pid"], "set": ["duration=2"]}


def test_exit_0_when_every_run_passes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = write_campaign(
        tmp_path / "ok.yaml",
        {**TINY, "name": "ok", "criteria": {"replace": [{"metric": "fell", "op": "==",
                                                          "limit": False}]}},
    )  # fmt: skip
    out = tmp_path / "out"
    proc = subprocess.run(
        [str(HIL), "campaign", "run", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "total: passed 1" in proc.stdout
    assert json.loads((out / "campaign.json").read_text())["exit_code"] == 0


def test_exit_1_when_a_run_fails(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    # kp 150 is PID's own gain; kp 1 cannot hold the robot.
    path = write_campaign(
        tmp_path / "mixed.yaml",
        {**TINY, "name": "mixed", "sweep": {"controller.params.kp": [150, 1]}},
    )
    rc = main(["campaign", "run", str(path), "--out", str(tmp_path / "out"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    outcomes = {r["params"]["controller.params.kp"]: r for r in summary["runs"]}
    assert outcomes[1]["outcome"] == "failed"
    assert "fell = true != limit false" in outcomes[1]["reasons"]
    assert rc == 1 == summary["exit_code"]


def test_exit_2_when_a_run_errors(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    # The firmware NAKs a negative gain: the rig refused the run, the law is not judged.
    path = write_campaign(
        tmp_path / "broken.yaml",
        {**TINY, "name": "broken", "sweep": {"controller.params.kp": [1, -100]}},
    )
    rc = main(["campaign", "run", str(path), "--out", str(tmp_path / "out"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    by_kp = {r["params"]["controller.params.kp"]: r for r in summary["runs"]}
    assert by_kp[1]["outcome"] == "failed"  # a failure does not hide the error
    assert by_kp[-100]["outcome"] == "error"
    assert "BAD_VALUE" in by_kp[-100]["reasons"][0]
    assert rc == 2 == summary["exit_code"]
    cases = junit_cases(tmp_path / "out" / "junit.xml")
    assert sorted(cases.values()) == ["error", "failed"]


def killing_runner(scenario: Any, **kw: Any) -> RunRecord:
    """run_scenario, with the virtual Mega's harness SIGKILLed 300 ticks into the run."""
    rigs: list[Rig] = []

    def progress(done: int, total: int) -> None:
        pid = getattr(rigs[0], "pid", None)
        if done >= 300 and pid is not None and not killed:
            os.kill(pid, signal.SIGKILL)
            killed.append(done)

    killed: list[int] = []
    return run_scenario(scenario, progress=progress, on_rig=rigs.append, plots=False, **kw)


@needs_elf
def test_a_killed_harness_errors_its_run_and_the_campaign_exits_2(tmp_path) -> None:  # type: ignore[no-untyped-def]
    campaign = load_campaign("paper", ["scenarios=[balance]", "controllers=[pid]",
                                       'set=["duration=1"]'])  # fmt: skip
    out = tmp_path / "out"
    summary = run_campaign(campaign, out, backend="virtual", runner=killing_runner)
    (run,) = summary["runs"]
    assert run["outcome"] == "error" and "harness" in run["reasons"][0]
    assert summary["exit_code"] == 2 and summary["counts"]["error"] == 1
    assert json.loads((out / "campaign.json").read_text())["exit_code"] == 2
    (case,) = ET.parse(out / "junit.xml").getroot().iter("testcase")
    assert case.find("error") is not None and case.find("failure") is None
    # The ticks before the kill are kept with the errored run.
    (trace,) = (out / "runs" / run["run_id"]).glob("*/trace.npz")
    assert trace.stat().st_size > 0
