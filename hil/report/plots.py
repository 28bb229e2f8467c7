"""Per-run figures in the paper's layout: stacked panels sharing the time axis."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from matplotlib import rc_context
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hil.criteria import Criterion
from hil.metrics import MetricSettings, event_starts
from hil.trace import Trace

_MAX_POINTS = 20_000  # beyond this, min/max decimation keeps spikes visible


def _decimate(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = t.shape[0]
    if n <= _MAX_POINTS:
        return t, y
    step = math.ceil(n / (_MAX_POINTS // 2))
    m = (n // step) * step
    tb = t[:m].reshape(-1, step)
    yb = y[:m].reshape(-1, step)
    tt = np.repeat(tb[:, 0], 2)
    yy = np.column_stack([np.nanmin(yb, axis=1), np.nanmax(yb, axis=1)]).ravel()
    return tt, yy


def _event_spans(trace: Trace) -> list[tuple[int, float, float]]:
    t, ev = trace["t"], trace["event"]
    spans = []
    for k, i0 in sorted(event_starts(ev).items(), key=lambda kv: kv[1]):
        on = np.flatnonzero(ev[i0:] == k)
        i1 = i0 + int(on[-1]) if on.size else i0
        spans.append((k, float(t[i0]), float(t[min(i1 + 1, t.shape[0] - 1)])))
    return spans


def _position_relevant(trace: Trace) -> bool:
    x, xr = trace["x"], trace["x_ref"]
    moved = np.nanmax(np.abs(x)) > 0.01 if np.any(np.isfinite(x)) else False
    return bool(np.any(xr != 0) or moved)


# Criteria whose limit is a level on one panel: metric -> (panel index key, scale).
_LIMIT_PANELS: dict[str, str] = {
    "lean_max_abs_deg": "lean (deg)",
    "effort_peak": "control effort (duty)",
    "flywheel_speed_peak_rad_s": "flywheel speed (rad/s)",
}


def _limit_lines(criteria: Iterable[Criterion] | None) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for c in criteria or ():
        panel = _LIMIT_PANELS.get(c.metric)
        if panel and c.op in ("<=", "<") and isinstance(c.limit, int | float):
            out.setdefault(panel, []).append(float(c.limit))
    return out


def _event_name(info: object) -> str:
    if isinstance(info, dict):
        return str(info.get("kind") or info.get("name") or "event")
    return "event"


def plot_run(
    trace: Trace,
    out_dir: str | Path,
    *,
    stem: str = "run",
    title: str | None = None,
    settings: MetricSettings | None = None,
    criteria: Iterable[Criterion] | None = None,
    formats: tuple[str, ...] = ("png", "svg"),
) -> list[Path]:
    """Lean (deg), lean rate (deg/s), duty, position (cm, when it moves), flywheel speed.

    Events are shaded across all panels and labelled on the top one; the lean panel
    carries the settling band ±`settings.settle_band_rad` around the setpoint and, when
    the robot fell, a line at the fall. Returns the written files.
    """
    s = settings or MetricSettings()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = trace["t"]
    deg = 180.0 / math.pi
    panels: list[tuple[str, list[tuple[str, np.ndarray]]]] = [
        ("lean (deg)", [("θ", trace["theta"] * deg), ("θ ref", trace["theta_ref"] * deg)]),
        ("lean rate (deg/s)", [("θ̇", trace["theta_dot"] * deg)]),
        ("control effort (duty)", [("lean", trace["duty_lean"]), ("drive", trace["duty_drive"])]),
    ]
    if len(trace) and _position_relevant(trace):
        panels.append(("position (cm)", [("x", trace["x"] * 100), ("x ref", trace["x_ref"] * 100)]))
    panels.append(("flywheel speed (rad/s)", [("φ̇", trace["phi_dot"])]))

    fig = Figure(figsize=(8.0, 2.0 * len(panels) + 0.6), layout="constrained")
    axes: list[Axes] = list(fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0])
    spans = _event_spans(trace) if len(trace) else []
    listed = trace.events
    fell = np.flatnonzero(trace["fallen"] != 0)
    for ax, (ylabel, series) in zip(axes, panels, strict=True):
        for j, (label, y) in enumerate(series):
            # A secondary series that is all zero (no drive, no setpoint) is just clutter.
            if y.shape[0] and np.any(np.isfinite(y)) and (j == 0 or np.any(y)):
                tt, yy = _decimate(t, y)
                ax.plot(tt, yy, lw=0.9, label=label)
        for _k, a, b in spans:
            ax.axvspan(a, b, color="tab:orange", alpha=0.25, lw=0)
            ax.axvline(a, color="tab:orange", lw=0.8)
        if fell.size:
            ax.axvline(t[fell[0]], color="tab:red", lw=1.2, ls="--")
        ax.set_ylabel(ylabel)
        ax.grid(True, lw=0.3)
        if len(ax.lines) > 1:
            ax.legend(loc="upper right", fontsize=7)
    lean_ax, effort_ax = axes[0], axes[2]
    limits = _limit_lines(criteria)
    for ax, (ylabel, _series) in zip(axes, panels, strict=True):
        for lim in limits.get(ylabel, []):
            for sign in (-1.0, 1.0):
                ax.axhline(sign * lim, color="tab:red", lw=0.8, ls="--")
    if len(trace):
        band = math.degrees(s.settle_band_rad)
        ref = trace["theta_ref"] * deg
        tt, rr = _decimate(t, ref)
        lean_ax.fill_between(
            tt,
            rr - band,
            rr + band,
            color="tab:green",
            alpha=0.15,
            lw=0,
            label=f"settling band ±{band:g}°",
        )
        lean_ax.legend(loc="upper right", fontsize=7)
        for lim in (-1.0, 1.0):
            effort_ax.axhline(lim, color="0.5", lw=0.6, ls=":")
        for k, a, _b in spans:
            info = listed[k] if 0 <= k < len(listed) else {}
            name = (
                info.get("kind") or info.get("name") or "event"
                if isinstance(info, dict)
                else "event"
            )
            lean_ax.annotate(
                f"#{k} {name}",
                (a, 1.0),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                va="top",
                ha="left",
                color="tab:orange",
            )
        if fell.size:
            lean_ax.annotate(
                "fell",
                (t[fell[0]], 0.0),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                va="bottom",
                color="tab:red",
            )
    else:
        lean_ax.text(0.5, 0.5, "empty trace", transform=lean_ax.transAxes, ha="center")
    axes[-1].set_xlabel("time (s)")
    if title:
        fig.suptitle(title, fontsize=10)
    written = []
    for fmt in formats:
        p = out / f"{stem}.{fmt}"
        # Real text in the SVG: searchable, and labels stay crisp when the page zooms.
        with rc_context({"svg.fonttype": "none"}):
            fig.savefig(p, format=fmt, dpi=120)
        written.append(p)
    return written
