"""Real-time support for the HIL loop: tick scheduling and timing summaries."""

from hil.rt.scheduler import (
    AppliedSettings,
    RealtimeSettings,
    Tick,
    TickScheduler,
    realtime_context,
)
from hil.rt.stats import LATE_BINS_S, summarize

__all__ = [
    "LATE_BINS_S",
    "AppliedSettings",
    "RealtimeSettings",
    "Tick",
    "TickScheduler",
    "realtime_context",
    "summarize",
]
