"""JUnit XML for CI (GitLab, Jenkins): one testcase per run.

classname = scenario, name = controller/seed/params. A failed run carries a <failure>
whose message is its failing criteria; an errored run an <error> (the rig broke, the
controller was not judged); an aborted run is <skipped>.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from hil.criteria import Outcome
from hil.report.records import RunRecord

_KEY_METRICS = ("lean_rmse_deg", "settling_time_s", "lean_max_abs_deg", "fell")


def junit_tree(runs: Sequence[RunRecord], suite_name: str = "bicycle-hil") -> ET.ElementTree:
    counts = {o: sum(1 for r in runs if r.outcome is o) for o in Outcome}
    total_time = sum(r.wall_time_s or 0.0 for r in runs)
    root = ET.Element(
        "testsuites",
        name=suite_name,
        tests=str(len(runs)),
        failures=str(counts[Outcome.FAILED]),
        errors=str(counts[Outcome.ERROR]),
        skipped=str(counts[Outcome.ABORTED]),
        time=f"{total_time:.3f}",
    )
    suite = ET.SubElement(
        root,
        "testsuite",
        name=suite_name,
        tests=str(len(runs)),
        failures=str(counts[Outcome.FAILED]),
        errors=str(counts[Outcome.ERROR]),
        skipped=str(counts[Outcome.ABORTED]),
        time=f"{total_time:.3f}",
    )
    for r in runs:
        case = ET.SubElement(
            suite,
            "testcase",
            classname=r.scenario,
            name=r.case_name(),
            time=f"{r.wall_time_s or 0.0:.3f}",
        )
        v = r.verdict
        if r.outcome is Outcome.FAILED:
            el = ET.SubElement(case, "failure", message="; ".join(v.reasons), type="criteria")
            el.text = "\n".join(v.reasons)
        elif r.outcome is Outcome.ERROR:
            el = ET.SubElement(case, "error", message=v.error or "run error", type="rig")
            el.text = "\n".join(v.reasons)
        elif r.outcome is Outcome.ABORTED:
            ET.SubElement(case, "skipped", message=v.error or "aborted")
        lines = [f"run {r.run_id} backend={r.backend} mode={r.mode} outcome={r.outcome.value}"]
        lines += [f"{k} = {r.metrics[k]}" for k in _KEY_METRICS if k in r.metrics]
        lines += [f"not applicable: {n.reason}" for n in v.not_applicable]
        if r.trace_dir is not None:
            lines.append(f"trace: {r.trace_dir}")
        # GitLab shows these as attachments of the test case.
        lines += [f"[[ATTACHMENT|{p}]]" for p in r.plots if p.suffix == ".png"]
        ET.SubElement(case, "system-out").text = "\n".join(lines)
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(
    path: str | Path, runs: Sequence[RunRecord], suite_name: str = "bicycle-hil"
) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    junit_tree(runs, suite_name).write(p, encoding="utf-8", xml_declaration=True)
    return p
