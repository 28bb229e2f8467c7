"""Running a campaign: process pool where the back-end allows, results stored as they land."""

from __future__ import annotations

import html
import json
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from hil.campaign.bisect import EnvelopeResult, Probe, bisect_envelope
from hil.campaign.expand import RunSpec, expand, run_id, search_bases
from hil.campaign.model import Campaign
from hil.criteria import Criterion, Outcome, RunContext, evaluate
from hil.report import RunRecord, write_campaign_report

# (scenario, backend, mode, port, out_dir) -> RunRecord; hil.runner.run_scenario by default.
Runner = Callable[..., RunRecord]


def exit_code(records: Sequence[RunRecord]) -> int:
    """0 every run passed; 1 some run failed; 2 some run errored or was aborted."""
    if any(r.outcome in (Outcome.ERROR, Outcome.ABORTED) for r in records):
        return 2
    if any(r.outcome is Outcome.FAILED for r in records):
        return 1
    return 0


def error_record(spec: RunSpec, backend: str, mode: str, message: str) -> RunRecord:
    """A run that broke before giving a verdict: outcome error, criteria all unjudged."""
    ctx = RunContext(backend=backend, mode=mode, error=message)  # type: ignore[arg-type]
    return RunRecord(
        run_id=spec.run_id,
        scenario=spec.scenario.name,
        controller=spec.controller,
        backend=backend,  # type: ignore[arg-type]
        mode=mode,  # type: ignore[arg-type]
        seed=spec.seed,
        params=spec.params,
        verdict=evaluate([], {}, ctx),  # no metrics to judge: the error is the verdict
    )


def _default_runner() -> Runner:
    from hil.runner import run_scenario  # lands with the HIL loop (hil/runner.py)

    return run_scenario


def _run_one(
    spec: RunSpec, backend: str, mode: str, port: str | None, out_dir: str, runner: Runner | None
) -> dict[str, Any]:
    """Worker body (top level so a process pool can pickle it). Never raises."""
    try:
        fn = runner or _default_runner()
        rec = fn(spec.scenario, backend=backend, mode=mode, port=port, out_dir=Path(out_dir))
        rec = rec.model_copy(
            update={"run_id": spec.run_id, "params": spec.params, "seed": spec.seed}
        )
    except Exception as e:  # a broken run is an `error` verdict, never a lost campaign
        msg = f"{type(e).__name__}: {e}"
        tb = traceback.format_exc(limit=6)
        rec = error_record(spec, backend, mode, msg)
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "error.txt").write_text(tb, encoding="utf-8")
    return rec.model_dump(mode="json")


# Native lockstep runs of one campaign share batched loops (hil.loop.lockstep_batch).
NATIVE_BATCH_MAX = 512


def _run_native_chunk(
    specs: Sequence[RunSpec], backend: str, mode: str, runs_dir: str
) -> list[dict[str, Any]]:
    """Worker body for a chunk of native lockstep specs: one batched loop, each record
    as `_run_one` would give it. A batch that breaks as a whole falls back to running
    its specs one by one (each then fails or not on its own). Never raises."""
    try:
        from hil.runner import run_native_batch

        recs = run_native_batch(
            [s.scenario for s in specs], [Path(runs_dir) / s.run_id for s in specs]
        )
        return [
            r.model_copy(
                update={"run_id": s.run_id, "params": s.params, "seed": s.seed}
            ).model_dump(mode="json")
            for s, r in zip(specs, recs, strict=True)
        ]
    except Exception:
        return [
            _run_one(s, backend, mode, None, str(Path(runs_dir) / s.run_id), None) for s in specs
        ]


def _batched(backend: str, mode: str, runner: Runner | None, n_specs: int) -> bool:
    return backend == "native" and mode == "lockstep" and runner is None and n_specs > 1


class ResultStore:
    """`runs.jsonl` (one line per finished run, flushed) and each run's `record.json`."""

    def __init__(self, out_dir: Path) -> None:
        self.out = out_dir
        self.out.mkdir(parents=True, exist_ok=True)
        self.path = out_dir / "runs.jsonl"
        self.path.write_text("", encoding="utf-8")
        self.records: dict[str, RunRecord] = {}

    def add(self, rec: RunRecord) -> None:
        self.records[rec.run_id] = rec
        data = rec.model_dump(mode="json")
        run_dir = self.out / "runs" / rec.run_id
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "record.json").write_text(json.dumps(data, indent=2), encoding="utf-8")
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(data) + "\n")
            f.flush()


def _jobs_for(backend: str, jobs: int | None) -> int:
    if backend == "serial":
        return 1  # one port, one board: runs are sequential
    return max(1, jobs or 1)


def run_specs(
    specs: Sequence[RunSpec],
    store: ResultStore,
    *,
    backend: str,
    mode: str,
    port: str | None = None,
    jobs: int | None = None,
    runner: Runner | None = None,
    on_done: Callable[[RunRecord], None] | None = None,
) -> list[RunRecord]:
    """Run every spec (in a process pool when jobs > 1) and store each as it finishes."""
    n = _jobs_for(backend, jobs)
    runs_dir = store.out / "runs"

    def finish(spec: RunSpec, data: dict[str, Any] | None, why: str = "") -> RunRecord:
        rec = (
            RunRecord.model_validate(data)
            if data is not None
            else error_record(spec, backend, mode, why)
        )
        store.add(rec)
        if on_done:
            on_done(rec)
        return rec

    out: dict[int, RunRecord] = {}
    if _batched(backend, mode, runner, len(specs)):
        # Chunks in spec order; with jobs > 1, one process per chunk at a time.
        size = min(NATIVE_BATCH_MAX, -(-len(specs) // n))
        chunks = [list(specs[i : i + size]) for i in range(0, len(specs), size)]
        if n == 1 or len(chunks) == 1:
            for c in chunks:
                for s, d in zip(c, _run_native_chunk(c, backend, mode, str(runs_dir)), strict=True):
                    out[s.index] = finish(s, d)
        else:
            from concurrent.futures import as_completed

            with ProcessPoolExecutor(max_workers=n) as pool:
                cfuts = {
                    pool.submit(_run_native_chunk, c, backend, mode, str(runs_dir)): c
                    for c in chunks
                }
                for f in as_completed(cfuts):
                    c = cfuts[f]
                    try:
                        datas: list[dict[str, Any] | None] = list(f.result())
                        why = ""
                    except Exception as e:
                        datas, why = [None] * len(c), f"{type(e).__name__}: {e}"
                    for s, d in zip(c, datas, strict=True):
                        out[s.index] = finish(s, d, why)
    elif n == 1:
        for s in specs:
            d = _run_one(s, backend, mode, port, str(runs_dir / s.run_id), runner)
            out[s.index] = finish(s, d)
    else:
        with ProcessPoolExecutor(max_workers=n) as pool:
            futs: dict[Future[dict[str, Any]], RunSpec] = {
                pool.submit(_run_one, s, backend, mode, port, str(runs_dir / s.run_id), runner): s
                for s in specs
            }
            from concurrent.futures import as_completed

            for f in as_completed(futs):
                s = futs[f]
                try:
                    out[s.index] = finish(s, f.result())
                except BrokenProcessPool as e:
                    out[s.index] = finish(s, None, f"worker process died: {e}")
                except Exception as e:
                    out[s.index] = finish(s, None, f"{type(e).__name__}: {e}")
    return [out[s.index] for s in specs]


# --- envelope ---------------------------------------------------------------------------


def _survived(rec: RunRecord, survive: str | list[str]) -> bool | None:
    if rec.outcome in (Outcome.ERROR, Outcome.ABORTED):
        return None
    if survive == "all":
        return rec.outcome is Outcome.PASSED
    judged = [r for r in rec.verdict.results if r.metric in survive]
    if not judged:
        return None
    return all(r.status in ("pass", "not_applicable") for r in judged)


def run_envelope(
    campaign: Campaign,
    store: ResultStore,
    *,
    backend: str,
    mode: str,
    port: str | None = None,
    jobs: int | None = None,
    runner: Runner | None = None,
    on_done: Callable[[RunRecord], None] | None = None,
) -> tuple[list[RunRecord], list[dict[str, Any]]]:
    """One bisection per (scenario, controller, sweep point, seed), searches in parallel."""
    env = campaign.envelope
    assert env is not None
    bases = search_bases(campaign)
    n = _jobs_for(backend, jobs)
    all_records: list[RunRecord] = []
    pool = ProcessPoolExecutor(max_workers=n) if n > 1 else None

    def search(label: str, scen: Any, seed: int, point: dict[str, Any]) -> dict[str, Any]:
        def probe(value: float) -> Probe:
            params = {**point, env.parameter: value}
            s = scen.with_overrides([f"{env.parameter}={value!r}"])
            spec = RunSpec(
                0,
                run_id(s.name, s.controller.name, seed, params),
                s,
                s.controller.name,
                seed,
                params,
            )
            rundir = str(store.out / "runs" / spec.run_id)
            if pool is None:
                data = _run_one(spec, backend, mode, port, rundir, runner)
            else:
                try:
                    data = pool.submit(_run_one, spec, backend, mode, port, rundir, runner).result()
                except Exception as e:
                    data = error_record(spec, backend, mode, f"{type(e).__name__}: {e}").model_dump(
                        mode="json"
                    )
            rec = RunRecord.model_validate(data)
            store.add(rec)
            all_records.append(rec)
            if on_done:
                on_done(rec)
            return Probe(value=value, survived=_survived(rec, env.survive), run_id=rec.run_id)

        res: EnvelopeResult = bisect_envelope(probe, env.low, env.high, env.tolerance, env.max_runs)
        return {
            "search": label,
            "scenario": scen.name,
            "controller": scen.controller.name,
            "seed": seed,
            "params": point,
            "parameter": env.parameter,
            "unit": env.unit,
            "survive": env.survive,
            **res.model_dump(mode="json"),
        }

    try:
        with ThreadPoolExecutor(max_workers=n) as threads:
            results = list(threads.map(lambda b: search(*b), bases))
    finally:
        if pool is not None:
            pool.shutdown()
    return all_records, results


def envelope_html(results: Sequence[dict[str, Any]], parameter: str, unit: str) -> str:
    rows = []
    for r in results:

        def f(v: Any) -> str:
            return "—" if v is None else f"{v:.4g}"

        rows.append(
            "<tr>"
            + "".join(
                f"<td>{html.escape(str(c))}</td>"
                for c in (
                    r["scenario"],
                    r["controller"],
                    r["seed"],
                    f(r["survived_max"]),
                    f(r["failed_min"]),
                    r["status"],
                    r["runs"],
                    r["note"],
                )
            )
            + "</tr>"
        )
    u = f" ({html.escape(unit)})" if unit else ""
    return (
        f'<section id="envelope"><h2>Envelope: largest {html.escape(parameter)}{u} survived</h2>'
        "<table><tr><th>scenario</th><th>controller</th><th>seed</th><th>survives up to</th>"
        "<th>fails from</th><th>status</th><th>runs</th><th>note</th></tr>"
        + "".join(rows)
        + "</table></section>"
    )


# --- whole campaign ---------------------------------------------------------------------


def summary_table(records: Sequence[RunRecord]) -> str:
    lines = [f"{'run':<60} {'outcome':<8} reasons"]
    for r in records:
        why = "; ".join(r.verdict.reasons)[:120]
        lines.append(f"{r.run_id:<60} {r.outcome.value:<8} {why}")
    counts = {o.value: sum(1 for r in records if r.outcome is o) for o in Outcome}
    lines.append("total: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    return "\n".join(lines)


def run_campaign(
    campaign: Campaign,
    out_dir: Path,
    *,
    backend: str | None = None,
    mode: str | None = None,
    port: str | None = None,
    jobs: int | None = None,
    junit: Path | None = None,
    runner: Runner | None = None,
    on_done: Callable[[RunRecord], None] | None = None,
) -> dict[str, Any]:
    """Run a campaign; write runs, `campaign.json`, the HTML report and JUnit.

    Returns the campaign summary (also in `campaign.json`), with `exit_code`.
    """
    backend = backend or campaign.backend
    mode = mode or campaign.mode
    out_dir = Path(out_dir)
    store = ResultStore(out_dir)
    envelopes: list[dict[str, Any]] = []
    if campaign.kind == "envelope":
        records, envelopes = run_envelope(
            campaign,
            store,
            backend=backend,
            mode=mode,
            port=port,
            jobs=jobs,
            runner=runner,
            on_done=on_done,
        )
    else:
        specs = expand(campaign)
        records = run_specs(
            specs,
            store,
            backend=backend,
            mode=mode,
            port=port,
            jobs=jobs,
            runner=runner,
            on_done=on_done,
        )
    report = write_campaign_report(
        out_dir, records, campaign.comparison_spec(), title=f"campaign {campaign.name}"
    )
    index = out_dir / "index.html"
    if envelopes and index.exists() and campaign.envelope is not None:
        text = index.read_text(encoding="utf-8")
        table = envelope_html(envelopes, campaign.envelope.parameter, campaign.envelope.unit)
        index.write_text(text.replace("</body>", table + "\n</body>"), encoding="utf-8")
    if junit is not None:
        from hil.report import write_junit

        write_junit(junit, records, suite_name=campaign.name)
    code = exit_code(records)
    summary = {
        "campaign": campaign.name,
        "kind": campaign.kind,
        "backend": backend,
        "mode": mode,
        "definition": campaign.model_dump(mode="json"),
        "exit_code": code,
        "counts": {o.value: sum(1 for r in records if r.outcome is o) for o in Outcome},
        "runs": [
            {
                "run_id": r.run_id,
                "scenario": r.scenario,
                "controller": r.controller,
                "seed": r.seed,
                "params": r.params,
                "outcome": r.outcome.value,
                "reasons": r.verdict.reasons,
            }
            for r in records
        ],
        "envelopes": envelopes,
        "report": str(index),
    }
    _ = report
    (out_dir / "campaign.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary


__all__ = [
    "Criterion",
    "ResultStore",
    "error_record",
    "exit_code",
    "run_campaign",
    "run_specs",
    "summary_table",
]
