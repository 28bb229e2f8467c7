"""Helpers for the agent tests."""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Live:
    url: str
    tokens: dict[str, str]
    data_dir: Path

    def client(self, role: str = "admin") -> httpx.Client:
        return httpx.Client(
            base_url=self.url, timeout=30, headers={"Authorization": f"Bearer {self.tokens[role]}"}
        )
