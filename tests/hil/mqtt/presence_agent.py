"""An agent-like process for the presence tests: ``python presence_agent.py URL RIG KA``.

Holds a Presence, prints ``ready`` once online, and exits cleanly on a ``quit`` line
on stdin (or is SIGKILLed by the test).
"""

from __future__ import annotations

import asyncio
import sys

from hil.mqtt.presence import Presence
from hil.mqtt.settings import MqttSettings


async def main(url: str, rig: str, keepalive: int) -> int:
    settings = MqttSettings.from_url(url)
    async with Presence(settings, rig, keepalive=keepalive) as presence:
        if not await presence.wait_connected(30.0):
            print("no broker", flush=True)
            return 2
        print("ready", flush=True)
        line = await asyncio.to_thread(sys.stdin.readline)
        if line.strip() != "quit":
            return 3
    print("bye", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main(sys.argv[1], sys.argv[2], int(sys.argv[3]))))
