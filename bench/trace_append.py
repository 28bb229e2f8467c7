"""Cost of appending one tick to a TraceBuilder (the real-time loop does it every 1.5 ms).

Prints one JSON line per append style: mean µs per tick over a 20 s run (13 334 ticks).
"""

from __future__ import annotations

import json
import time

from hil.trace import COLUMNS, TraceBuilder

TICKS = 13_334  # 20 s at 1.5 ms


def _bench(style: str) -> dict[str, float | str | int]:
    builder = TraceBuilder(capacity=1024)  # small on purpose: growth is part of the cost
    row = tuple(c.fill for c in COLUMNS)
    start = time.perf_counter()
    if style == "append_row":
        for _ in range(TICKS):
            builder.append_row(row)
    else:
        for i in range(TICKS):
            builder.append(t=i * 0.0015, seq=i, theta=0.01, theta_dot=0.0, duty_lean=0.1)
    elapsed = time.perf_counter() - start
    trace = builder.build()
    return {
        "bench": "trace_append",
        "style": style,
        "ticks": len(trace),
        "us_per_tick": 1e6 * elapsed / TICKS,
        "budget_fraction_of_1p5ms": elapsed / TICKS / 0.0015,
    }


if __name__ == "__main__":
    for style in ("append_row", "append_kwargs"):
        print(json.dumps(_bench(style)))
