"""Bounded retry of a real-time run cut by a host stall, for the end-to-end tests.

On the shared VM a host stall (the loop woke > 2 periods late and the firmware's
3-period sensor timeout fired: `error` "host stalled X ms at tick k ...",
docs/hil_loop.md) can end a 20 s real-time run early; it says nothing about the rig.
`retry_host_stalls(attempt)` runs `attempt()` up to `attempts` times while — and only
while — the run ends with such an error. Any other outcome (passed, `failed`, any
other error) is returned at once for the test to judge: a failing run is never
retried. If every attempt was cut, the test is skipped with every attempt's reason.
Each attempt is printed (pytest shows it with `-rA`/`-s` and on failure).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import pytest

HOST_STALL = "host stalled"
T = TypeVar("T")


def retry_host_stalls(
    attempt: Callable[[], T], error_of: Callable[[T], str | None], *, attempts: int = 3
) -> tuple[T, list[str]]:
    """Returns the first run not cut by a host stall, and the reasons of the cut ones."""
    if attempts < 1:
        raise ValueError(f"attempts: {attempts} must be >= 1")
    cut: list[str] = []
    for i in range(1, attempts + 1):
        res = attempt()
        err = error_of(res)
        if not (err or "").startswith(HOST_STALL):
            print(f"real-time attempt {i}/{attempts}: {err or 'no error'} (kept)")
            return res, cut
        print(f"real-time attempt {i}/{attempts}: cut by the host: {err}")
        cut.append(err or "")
    pytest.skip(
        f"all {attempts} real-time attempts were cut by host stalls (this host, not the "
        "rig): " + " | ".join(f"{i}: {e}" for i, e in enumerate(cut, 1))
    )
