from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from report_fixtures import decay_trace

from hil.criteria import Criterion
from hil.report import plot_run
from hil.trace import Trace, TraceBuilder

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_png_and_svg_written(tmp_path: Path) -> None:
    crit = [Criterion.at_most("lean_max_abs_deg", 5.0)]
    paths = plot_run(decay_trace(), tmp_path, stem="balance", title="t", criteria=crit)
    assert [p.name for p in paths] == ["balance.png", "balance.svg"]
    assert paths[0].read_bytes()[:8] == PNG_MAGIC
    svg = ET.parse(paths[1]).getroot()
    assert svg.tag.endswith("svg")
    text = paths[1].read_text()
    assert "#0 push" in text  # the event is labelled
    assert "position (cm)" not in text  # nothing moved: no position panel


def test_position_panel_when_moving(tmp_path: Path) -> None:
    b = TraceBuilder()
    for i in range(2000):
        b.append(t=i * 0.0015, theta=0.0, x=min(0.2 * i * 0.0015, 0.5), x_ref=0.5)
    (svg,) = plot_run(b.build(), tmp_path, formats=("svg",))
    assert "position (cm)" in svg.read_text()


def test_empty_and_partial_traces_plot(tmp_path: Path) -> None:
    (p,) = plot_run(Trace.empty(), tmp_path, stem="empty", formats=("png",))
    assert p.read_bytes()[:8] == PNG_MAGIC
    b = TraceBuilder()
    for i in range(10):
        b.append(t=i * 0.0015, theta=0.01 * i, fallen=int(i > 6))
    (s,) = plot_run(b.build(), tmp_path, stem="fell", formats=("svg",))
    assert "fell" in s.read_text()
