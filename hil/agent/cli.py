"""`hil agent`: serve one rig for a service, over its REST API."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any


def add_cli(sub: Any) -> None:
    p = sub.add_parser("agent", help="run a rig agent against a service (REST)")
    p.add_argument("--url", default=os.environ.get("HIL_SERVICE_URL", "http://127.0.0.1:8000"))
    p.add_argument("--rig", required=True, help="registered rig name this agent serves")
    p.add_argument("--token", default=None, help="agent token (default: $HIL_TOKEN)")
    p.add_argument("--poll", type=float, default=1.0, help="seconds between empty claims")
    p.add_argument(
        "--mqtt",
        default=os.environ.get("HIL_MQTT_URL"),
        help="broker URL for presence, wake-ups and live telemetry (default: $HIL_MQTT_URL; "
        "unset: REST polling only)",
    )
    p.add_argument(
        "--telemetry-hz", type=float, default=50.0, help="live telemetry rate (plant time)"
    )
    p.add_argument("--work-dir", type=Path, default=None)
    p.add_argument("--keep-work", action="store_true", help="keep each run's local files")
    p.add_argument("--die-with-parent", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=_cmd_agent)


def _cmd_agent(args: argparse.Namespace) -> int:
    from hil.agent.worker import Agent, AgentSettings, die_with_parent

    token = args.token or os.environ.get("HIL_TOKEN")
    if not token:
        print(
            "hil agent: no token (--token or $HIL_TOKEN; `hil token create --role agent`)",
            file=sys.stderr,
        )
        return 2
    from hil.mqtt.settings import MqttSettings, MqttSettingsError

    try:
        mqtt = MqttSettings.from_url(args.mqtt)
    except MqttSettingsError as e:
        print(f"hil agent: --mqtt: {e}", file=sys.stderr)
        return 2
    if not args.telemetry_hz > 0:
        print(f"hil agent: --telemetry-hz must be > 0, got {args.telemetry_hz}", file=sys.stderr)
        return 2
    if args.die_with_parent:
        die_with_parent()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s agent %(message)s")
    kw: dict[str, Any] = {
        "url": args.url,
        "token": token,
        "rig": args.rig,
        "poll_s": args.poll,
        "keep_work": args.keep_work,
        "mqtt": mqtt,
        "telemetry_hz": args.telemetry_hz,
    }
    if args.work_dir is not None:
        kw["work_dir"] = args.work_dir
    agent = Agent(AgentSettings(**kw))

    def _stop(_sig: int, _frm: Any) -> None:
        agent.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    agent.run_forever()
    return 0
