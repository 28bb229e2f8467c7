"""Real-time support for the HIL loop: tick scheduling and process settings."""

from hil.rt.scheduler import (
    AppliedSettings,
    RealtimeSettings,
    Tick,
    TickScheduler,
    realtime_context,
)

__all__ = [
    "AppliedSettings",
    "RealtimeSettings",
    "Tick",
    "TickScheduler",
    "realtime_context",
]
