"""The `hil` command line."""

from __future__ import annotations

import argparse
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from plant_emulator.demo import main as demo_main

    return demo_main()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description="bicycle-hil test rig")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on its embedded defaults")
    demo.set_defaults(func=_cmd_demo)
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
