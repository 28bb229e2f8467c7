"""`hil scenarios` and `hil campaign ...` subcommands (hooked into hil/cli.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from hil.scenario import ScenarioError, builtin_scenarios, load_scenario

    rows: list[dict[str, Any]] = []
    for name in builtin_scenarios():
        try:
            s = load_scenario(name)
        except ScenarioError as e:
            print(str(e), file=sys.stderr)
            return 2
        rows.append(
            {
                "name": s.name,
                "description": s.description,
                "duration_s": s.duration,
                "variant": s.plant.variant,
                "controller": s.controller.name,
                "criteria": len(s.criteria),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':<24} {'dur s':>6} {'variant':<7} {'ctl':<8} {'crit':>4}  description")
    for r in rows:
        print(
            f"{r['name']:<24} {r['duration_s']:>6g} {r['variant']:<7} {r['controller']:<8} "
            f"{r['criteria']:>4}  {r['description']}"
        )
    return 0


def _cmd_campaign_run(args: argparse.Namespace) -> int:
    from hil.campaign import CampaignError, load_campaign, run_campaign, summary_table
    from hil.report import RunRecord

    try:
        campaign = load_campaign(args.campaign, args.set or ())
    except (CampaignError, ValueError) as e:
        print(str(e), file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("results") / f"campaign-{campaign.name}"

    def progress(rec: RunRecord) -> None:
        if not args.json:
            print(f"  {rec.outcome.value:<7} {rec.run_id}", file=sys.stderr, flush=True)

    try:
        summary = run_campaign(
            campaign,
            out,
            backend=args.backend,
            mode=args.mode,
            port=args.port,
            jobs=args.jobs,
            junit=Path(args.junit) if args.junit else None,
            on_done=progress,
        )
    except (CampaignError, ValueError) as e:
        print(str(e), file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        recs = [
            RunRecord.model_validate_json((out / "runs" / r["run_id"] / "record.json").read_text())
            for r in summary["runs"]
        ]
        print(summary_table(recs))
        for env in summary["envelopes"]:
            print(
                f"envelope {env['scenario']}/{env['controller']}: survives up to "
                f"{env['survived_max']} fails from {env['failed_min']} ({env['status']}) "
                f"{env['note']}"
            )
        print(f"report: {summary['report']}  campaign.json: {out / 'campaign.json'}")
    return int(summary["exit_code"])


def add_cli(sub: Any) -> None:
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=_cmd_scenarios)

    camp = sub.add_parser("campaign", help="run test campaigns")
    csub = camp.add_subparsers(dest="campaign_command", required=True)
    run = csub.add_parser("run", help="run a campaign file or built-in campaign")
    run.add_argument("campaign", help="campaign YAML path or built-in name (paper, ...)")
    run.add_argument("--backend", choices=["native", "virtual", "serial"], default=None)
    run.add_argument("--mode", choices=["lockstep", "realtime"], default=None)
    run.add_argument("--port", default=None, help="serial port for --backend serial")
    run.add_argument("--jobs", type=int, default=1, help="parallel runs (not for serial)")
    run.add_argument("--junit", default=None, help="also write JUnit XML here")
    run.add_argument("--json", action="store_true", help="print campaign.json to stdout")
    run.add_argument("--out", default=None, help="output directory")
    run.add_argument("--set", action="append", help="override a campaign field (dotted=value)")
    run.set_defaults(func=_cmd_campaign_run)
