from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from hil.criteria import Outcome
from hil.report import RunRecord, write_junit


def test_junit_parses_and_matches_verdicts(tmp_path: Path, records: list[RunRecord]) -> None:
    path = write_junit(tmp_path / "junit.xml", records, suite_name="nightly")
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    suites = root.findall("testsuite")
    assert len(suites) == 1
    suite = suites[0]
    cases = suite.findall("testcase")
    assert len(cases) == len(records)
    by_outcome = {o: [r for r in records if r.outcome is o] for o in Outcome}
    assert suite.get("tests") == str(len(records))
    assert suite.get("failures") == str(len(by_outcome[Outcome.FAILED]))
    assert suite.get("errors") == str(len(by_outcome[Outcome.ERROR]))
    assert suite.get("skipped") == str(len(by_outcome[Outcome.ABORTED]))
    assert by_outcome[Outcome.FAILED] and by_outcome[Outcome.PASSED]  # the fixture mixes
    for case, rec in zip(cases, records, strict=True):
        assert case.get("classname") == rec.scenario
        assert case.get("name") == rec.case_name()
        float(case.get("time") or "x")
        fail, err, skip = case.find("failure"), case.find("error"), case.find("skipped")
        if rec.outcome is Outcome.PASSED:
            assert fail is None and err is None and skip is None
        elif rec.outcome is Outcome.FAILED:
            assert fail is not None and err is None
            assert fail.get("message") == "; ".join(rec.verdict.reasons)
            assert "lean_rmse_deg" in (fail.get("message") or "")
        elif rec.outcome is Outcome.ERROR:
            assert err is not None and fail is None
            assert err.get("message") == "no HELLO from /dev/ttyACM0"
        else:
            assert skip is not None and skip.get("message") == "cancelled by user"
    names = {c.get("name") for c in cases}
    assert "ribtc/seed=3/push_n=4.0" in names
