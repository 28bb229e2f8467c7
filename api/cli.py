"""`hil serve` and `hil token`."""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from api.config import Settings


def add_cli(sub: Any) -> None:
    s = sub.add_parser("serve", help="run the service (+ one local agent per rig)")
    _db_args(s)
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument(
        "--rig",
        action="append",
        default=[],
        metavar="NAME:BACKEND[:PORT]",
        help="register (or update) a rig; repeatable (default: local-virtual:virtual)",
    )
    s.add_argument("--no-agents", action="store_true", help="do not start local agents")
    s.add_argument("--log-level", default="warning")
    s.set_defaults(func=_cmd_serve)

    t = sub.add_parser("token", help="manage API tokens (directly in the database)")
    tsub = t.add_subparsers(dest="token_command", required=True)
    c = tsub.add_parser("create", help="create a token and print it (shown once)")
    _db_args(c)
    c.add_argument("--role", required=True, choices=["viewer", "operator", "admin", "agent"])
    c.add_argument("--name", required=True)
    c.set_defaults(func=_cmd_token_create)
    ls = tsub.add_parser("list", help="list tokens (never their values)")
    _db_args(ls)
    ls.set_defaults(func=_cmd_token_list)
    rv = tsub.add_parser("revoke", help="revoke a token by name")
    _db_args(rv)
    rv.add_argument("--name", required=True)
    rv.set_defaults(func=_cmd_token_revoke)


def _db_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-dir", type=Path, default=None, help="default $HIL_DATA_DIR or ./data")
    p.add_argument("--database-url", default=None, help="default $HIL_DATABASE_URL or SQLite")


def settings_from(args: argparse.Namespace) -> Settings:
    over: dict[str, Any] = {}
    if args.data_dir is not None:
        over["data_dir"] = args.data_dir
    if args.database_url:
        over["database_url"] = args.database_url
    return Settings.from_env(**over)


def _sessions(settings: Settings) -> Any:
    from api import db

    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = db.make_engine(settings.db_url)
    db.migrate(engine)
    return db.session_factory(engine)


def _cmd_token_create(args: argparse.Namespace) -> int:
    from api import auth, db

    with db.transaction(_sessions(settings_from(args))) as s:
        try:
            _row, token = auth.create_token(s, name=args.name, role=args.role)
        except ValueError as e:
            print(f"hil token create: {e}", file=sys.stderr)
            return 2
    print(token)
    return 0


def _cmd_token_list(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from api import db
    from api.models import ApiToken

    with db.transaction(_sessions(settings_from(args))) as s:
        for t in s.scalars(select(ApiToken).order_by(ApiToken.id)):
            state = "revoked" if t.revoked else "active"
            print(f"{t.id}\t{t.name}\t{t.role}\t{state}\t{t.created_at:%Y-%m-%d %H:%M}")
    return 0


def _cmd_token_revoke(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from api import db
    from api.models import ApiToken

    with db.transaction(_sessions(settings_from(args))) as s:
        t = s.scalar(select(ApiToken).where(ApiToken.name == args.name))
        if t is None:
            print(f"hil token revoke: no token named {args.name!r}", file=sys.stderr)
            return 2
        t.revoked = True
    return 0


def parse_rig(spec: str) -> dict[str, Any]:
    parts = spec.split(":", 2)
    if len(parts) < 2 or parts[1] not in ("native", "virtual", "serial"):
        raise SystemExit(f"--rig {spec!r}: expected NAME:native|virtual|serial[:PORT]")
    return {"name": parts[0], "backend": parts[1], "port": parts[2] if len(parts) > 2 else None}


def register_rigs(sessions: Any, rigs: list[dict[str, Any]]) -> list[str]:
    """Upsert the configured rigs; all rig names when none are configured."""
    from sqlalchemy import select

    from api import db
    from api.models import Rig

    with db.transaction(sessions) as s:
        for spec in rigs:
            row = s.scalar(select(Rig).where(Rig.name == spec["name"]))
            if row is None:
                s.add(Rig(**spec))
            else:
                row.backend, row.port = spec["backend"], spec["port"]
        if not rigs and s.scalar(select(Rig).limit(1)) is None:
            s.add(Rig(name="local-virtual", backend="virtual"))
        s.flush()
        names = [r["name"] for r in rigs] or list(s.scalars(select(Rig.name).order_by(Rig.id)))
    return names


def local_agent_token(sessions: Any, name: str) -> str:
    """A fresh agent token for this server's own agents (the previous one is replaced)."""
    from sqlalchemy import delete

    from api import auth, db
    from api.models import ApiToken

    with db.transaction(sessions) as s:
        s.execute(delete(ApiToken).where(ApiToken.name == name))
        _row, token = auth.create_token(s, name=name, role="agent")
    return token


def spawn_agent(url: str, rig: str, token: str, data_dir: Path) -> subprocess.Popen[bytes]:
    env = dict(os.environ, HIL_TOKEN=token)
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil.cli",
            "agent",
            "--url",
            url,
            "--rig",
            rig,
            "--work-dir",
            str(data_dir / "agent-work" / rig),
            "--die-with-parent",
        ],
        env=env,
    )


def _cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from api.app import create_app

    settings = settings_from(args)
    sessions = _sessions(settings)  # migrations applied here, before anything listens
    rigs = register_rigs(sessions, [parse_rig(r) for r in args.rig])
    url = f"http://{args.host}:{args.port}"
    agents: list[subprocess.Popen[bytes]] = []
    if not args.no_agents:
        token = local_agent_token(sessions, f"local-agents@{socket.gethostname()}:{args.port}")
        agents = [spawn_agent(url, rig, token, settings.data_dir) for rig in rigs]
    app = create_app(settings, migrate=False)
    print(
        f"hil serve: {url} (docs {url}/docs), data {settings.data_dir.resolve()}, "
        f"database {app.state.engine.dialect.name}, rigs {rigs}",
        flush=True,
    )
    try:
        uvicorn.Server(
            uvicorn.Config(app, host=args.host, port=args.port, log_level=args.log_level)
        ).run()
    finally:
        for p in agents:
            p.terminate()
        for p in agents:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    return 0
