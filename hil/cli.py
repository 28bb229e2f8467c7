"""The `hil` command line."""

from __future__ import annotations

import argparse
import sys

EXIT_CODES = {"passed": 0, "failed": 1, "error": 2, "aborted": 2}


def _progress_bar(enabled: bool):  # type: ignore[no-untyped-def]
    """A progress bar on stderr for long runs (none when stderr is not a terminal)."""
    if not enabled or not sys.stderr.isatty():
        return None
    last = [-1]

    def show(done: int, total: int) -> None:
        pct = 100 * done // max(total, 1)
        if pct == last[0]:
            return
        last[0] = pct
        n = pct * 30 // 100
        sys.stderr.write(f"\r[{'#' * n}{'.' * (30 - n)}] {pct:3d}% ({done}/{total} ticks)")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _summary(rec: object) -> str:
    from hil.report import RunRecord

    assert isinstance(rec, RunRecord)
    m = rec.metrics

    def f(name: str, unit: str = "", scale: float = 1.0) -> str:
        v = m.get(name)
        if v is None:
            return "n/a"
        if isinstance(v, bool):
            return str(v).lower()
        return f"{v * scale:.4g}{unit}"

    lines = [
        f"run {rec.run_id}",
        f"  scenario {rec.scenario}  controller {rec.controller}  backend {rec.backend}"
        f"  mode {rec.mode}  seed {rec.seed}",
        f"  lean RMSE {f('lean_rmse_deg', ' deg')}  max {f('lean_max_abs_deg', ' deg')}"
        f"  settling {f('settling_time_s', ' s')}  fell {f('fell')}",
        f"  fw cycles max {f('fw_cycles_max')}  rtt p99 {f('rtt_p99_s', ' ms', 1e3)}"
        f"  deadline misses {f('deadline_misses')}  bad frames {f('bad_frames')}",
        f"verdict: {rec.verdict.outcome.upper()}",
    ]
    lines += [f"  - {r}" for r in rec.verdict.reasons]
    na = [r.name for r in rec.verdict.not_applicable]
    if na:
        lines.append(f"  not applicable here: {', '.join(na)}")
    lines.append(f"trace: {rec.trace_dir}")
    lines += [f"plot:  {p}" for p in rec.plots]
    return "\n".join(lines)


def _record_json(rec: object) -> str:
    import json

    from hil.report import RunRecord

    assert isinstance(rec, RunRecord)
    return json.dumps(
        {
            "run_id": rec.run_id,
            "scenario": rec.scenario,
            "controller": rec.controller,
            "verdict": rec.verdict.outcome.value,
            "reasons": rec.verdict.reasons,
            "error": rec.verdict.error,
            "backend": rec.backend,
            "mode": rec.mode,
            "seed": rec.seed,
            "metrics": rec.metrics,
            "trace": str(rec.trace_dir) if rec.trace_dir else None,
            "plots": [str(p) for p in rec.plots],
            "wall_time_s": rec.wall_time_s,
        },
        allow_nan=False,
        default=str,
    )


def _parse_seeds(text: str) -> list[int]:
    """'1-64' or '3,5,9' (or both: '1-4,10') → the seeds, in order."""
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        if sep:
            a, b = int(lo), int(hi)
            if b < a:
                raise ValueError(f"--seeds: {part!r} is an empty range")
            out += range(a, b + 1)
        else:
            out.append(int(lo))
    return out


def _cmd_run_seeds(args: argparse.Namespace) -> int:
    """One scenario over many seeds, native lockstep, the loops batched."""
    from hil.runner import _with_controller, run_native_batch
    from hil.scenario import ScenarioError, load_scenario

    try:
        if args.backend != "native" or args.mode != "lockstep":
            raise ValueError("--seeds batches native lockstep runs: use --backend native")
        seeds = _parse_seeds(args.seeds)
        base = _with_controller(
            load_scenario(args.scenario, tuple(args.set or ())), args.controller
        )
        scs = [base.with_overrides([f"seed={s}"]) for s in seeds]
        recs = run_native_batch(scs, [args.out] * len(scs), plots=not args.no_plots)
    except (ScenarioError, ValueError, FileNotFoundError) as e:
        print(f"hil run: {e}", file=sys.stderr)
        return 2
    for rec in recs:
        print(_record_json(rec) if args.json else _summary(rec))
    return max(EXIT_CODES.get(r.verdict.outcome.value, 2) for r in recs)


def _cmd_run(args: argparse.Namespace) -> int:
    from hil.runner import run_scenario
    from hil.scenario import ScenarioError

    if args.seeds is not None:
        return _cmd_run_seeds(args)
    if args.heartbeat and args.backend != "serial":
        print(
            "hil run: --heartbeat is for the serial back-end (the virtual back-end's own "
            "harness has one already)",
            file=sys.stderr,
        )
        return 2

    try:
        rec = run_scenario(
            args.scenario,
            backend=args.backend,
            mode=args.mode,
            port=args.port,
            out_dir=args.out,
            controller=args.controller,
            seed=args.seed,
            overrides=tuple(args.set or ()),
            progress=_progress_bar(not args.json),
            rig_options={"heartbeat": args.heartbeat} if args.heartbeat else None,
        )
    except (ScenarioError, ValueError, FileNotFoundError) as e:
        print(f"hil run: {e}", file=sys.stderr)
        return 2
    print(_record_json(rec) if args.json else _summary(rec))
    return EXIT_CODES.get(rec.verdict.outcome.value, 2)


def _cmd_demo(args: argparse.Namespace) -> int:
    """The built-in balance scenario, RIBTC firmware ELF on the virtual Mega, lockstep."""
    if not args.single:  # the service's demo (api/demo.py): the paper campaign over REST
        from api.demo import run_demo

        return run_demo(args)
    from hil.runner import run_scenario

    print("hil demo: built-in 'balance' scenario (RIBTC, 1.5 deg, 20 s), firmware ELF on")
    print("the virtual Mega in lockstep (simulated time, exact timing) ...", flush=True)
    rec = run_scenario(
        "balance",
        backend="virtual",
        mode="lockstep",
        out_dir=args.out,
        progress=_progress_bar(True),
    )
    print(_summary(rec))
    return 0 if rec.verdict.outcome.value in ("passed", "failed") else 2


def _add_run_cli(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    run = sub.add_parser("run", help="run one scenario on a rig back-end")
    run.add_argument("scenario", help="scenario file or built-in name (hil scenarios)")
    run.add_argument("--backend", choices=("virtual", "native", "serial"), default="virtual")
    run.add_argument("--port", help="serial port of a real board (serial back-end)")
    run.add_argument(
        "--heartbeat",
        metavar="FILE",
        help="serial back-end on a virtual Mega's pty: its --heartbeat file, so it holds "
        "its clock while this loop stalls",
    )
    run.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    run.add_argument("--controller", help="firmware controller name (overrides the scenario)")
    run.add_argument("--seed", type=int, help="seed (overrides the scenario)")
    run.add_argument(
        "--seeds",
        metavar="LIST",
        help="one run per seed ('1-64', '3,5,9'): native lockstep, the loops batched",
    )
    run.add_argument("--no-plots", action="store_true", help="with --seeds: no plots per run")
    run.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="dotted.key=value override"
    )
    run.add_argument("--out", default="runs", help="directory for the run (default: runs)")
    run.add_argument("--json", action="store_true", help="one JSON object on stdout")
    run.set_defaults(func=_cmd_run_defaults)


def _cmd_run_defaults(args: argparse.Namespace) -> int:
    if args.mode is None:  # a real board has only its own clock
        args.mode = "realtime" if args.backend == "serial" else "lockstep"
    return _cmd_run(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description="bicycle-hil test rig")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on its embedded defaults")
    demo.add_argument("--out", default="runs", help="directory for the run (default: runs)")
    demo.add_argument(
        "--single",
        action="store_true",
        help="one lockstep balance run instead of the paper campaign over REST",
    )
    demo.add_argument(
        "--keep-serving", action="store_true", help="leave the demo service up (Ctrl-C to stop)"
    )
    demo.set_defaults(func=_cmd_demo)
    _add_run_cli(sub)
    from hil.firmware import add_cli as add_firmware_cli

    add_firmware_cli(sub)
    from hil.campaign.cli import add_cli as add_campaign_cli

    add_campaign_cli(sub)
    from api.cli import add_cli as add_service_cli
    from hil.agent.cli import add_cli as add_agent_cli

    add_service_cli(sub)
    add_agent_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
