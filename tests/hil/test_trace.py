from __future__ import annotations

import csv
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.trace import (
    COLUMN_NAMES,
    COLUMNS,
    MCAP_EVENTS_TOPIC,
    MCAP_TICK_CHANNELS,
    Trace,
    TraceBuilder,
    TraceError,
)

DT = 0.0015


def _random_trace(n: int, seed: int = 7) -> Trace:
    rng = np.random.default_rng(seed)
    b = TraceBuilder(capacity=8)  # tiny on purpose: exercises growth
    for i in range(n):
        b.append(
            t=i * DT,
            seq=i,
            theta=float(rng.normal(0, 0.01)),
            theta_dot=float(rng.normal(0, 0.1)),
            phi_dot=float(rng.normal(0, 50)),
            x=float(rng.normal()),
            incl_raw=int(rng.integers(-2000, 2000)),
            duty_lean=float(rng.uniform(-1, 1)),
            sat=int(rng.integers(0, 16)),
            fw_cycles=int(rng.integers(1000, 9000)),
            rtt=float(rng.uniform(1e-4, 9e-4)),
            lateness=math.nan if i % 3 else float(rng.uniform(0, 1e-4)),
            event=0 if 10 <= i < 20 else (1 if 30 <= i < 35 else -1),
        )
    return b.build(meta={"seed": seed, "events": [{"kind": "push"}, {"kind": "step"}]})


def test_builder_fills_documented_defaults() -> None:
    b = TraceBuilder()
    b.append(t=0.0, theta=0.1)
    tr = b.build()
    assert len(tr) == 1
    for spec in COLUMNS:
        assert tr[spec.name].dtype == np.dtype(spec.dtype)
    assert math.isnan(tr["lateness"][0])
    assert tr["fw_cycles"][0] == -1 and tr["event"][0] == -1
    assert tr["theta"][0] == 0.1


def test_append_row_and_append_agree() -> None:
    a, b = TraceBuilder(capacity=2), TraceBuilder(capacity=2)
    for i in range(5):
        a.append(t=i * DT, seq=i)
        row = [c.fill for c in COLUMNS]
        row[0], row[1] = i * DT, i
        b.append_row(tuple(row))
    assert a.build().digest() == b.build().digest()


def test_unknown_column_named_in_error() -> None:
    with pytest.raises(TraceError, match="thetta"):
        TraceBuilder().append(thetta=1.0)
    cols = {c.name: np.zeros(3, c.dtype) for c in COLUMNS}
    cols["bogus"] = np.zeros(3)
    with pytest.raises(TraceError, match="bogus"):
        Trace(cols)


def test_validation_length_and_dtype() -> None:
    cols = {c.name: np.zeros(3, c.dtype) for c in COLUMNS}
    cols["rtt"] = np.zeros(4)
    with pytest.raises(TraceError, match=r"'rtt'.*length 4"):
        Trace(cols)
    cols["rtt"] = np.zeros(3)
    cols["seq"] = np.zeros(3, dtype=np.float64)  # float cannot silently become a counter
    with pytest.raises(TraceError, match="'seq'"):
        Trace(cols)
    del cols["seq"]
    with pytest.raises(TraceError, match=r"missing.*seq"):
        Trace(cols)


def test_save_load_bit_exact_and_digest_stable(tmp_path: Path) -> None:
    tr = _random_trace(200)
    d0 = tr.digest()
    tr.save(tmp_path / "run")
    back = Trace.load(tmp_path / "run")
    assert back.digest() == d0
    for name in COLUMN_NAMES:
        assert back[name].dtype == tr[name].dtype
        assert back[name].tobytes() == tr[name].tobytes()
    assert back.meta["seed"] == 7 and back.meta["ticks"] == 200
    assert json.loads((tmp_path / "run" / "run.json").read_text())["digest"] == d0


def test_digest_sees_a_single_bit() -> None:
    tr = _random_trace(50)
    cols = {n: tr[n].copy() for n in COLUMN_NAMES}
    cols["theta"][17] = np.nextafter(cols["theta"][17], 1.0)
    assert Trace(cols).digest() != tr.digest()
    # Metadata is not part of the digest: start times and versions differ run to run.
    assert Trace(tr.columns, {"started": "now"}).digest() == tr.digest()


def test_altered_file_detected(tmp_path: Path) -> None:
    tr = _random_trace(20)
    tr.save(tmp_path)
    meta = json.loads((tmp_path / "run.json").read_text())
    meta["digest"] = "0" * 64
    (tmp_path / "run.json").write_text(json.dumps(meta))
    with pytest.raises(TraceError, match="digest"):
        Trace.load(tmp_path)


def test_partial_and_empty_traces_round_trip(tmp_path: Path) -> None:
    b = TraceBuilder()
    for i in range(7):
        b.append(t=i * DT)
    partial = b.build(meta={"error": "serial link lost at tick 7"})
    partial.save(tmp_path / "p")
    back = Trace.load(tmp_path / "p")
    assert len(back) == 7 and back.meta["error"].startswith("serial")
    Trace.empty().save(tmp_path / "e")
    assert len(Trace.load(tmp_path / "e")) == 0
    Trace.empty().to_mcap(tmp_path / "e" / "run.mcap")


def test_csv_export(tmp_path: Path) -> None:
    tr = _random_trace(30)
    with open(tr.to_csv(tmp_path / "t.csv"), newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == COLUMN_NAMES
    assert len(rows) == 31
    j = COLUMN_NAMES.index("theta")
    assert [float(r[j]) for r in rows[1:]] == tr["theta"].tolist()  # repr round-trips


def test_mcap_reads_back_with_counts_and_times(tmp_path: Path) -> None:
    n = 40
    tr = _random_trace(n)
    path = tr.to_mcap(tmp_path / "run.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        msgs = list(reader.iter_messages())
    counts = Counter(ch.topic for _, ch, _ in msgs)
    for topic in MCAP_TICK_CHANNELS:
        assert counts[topic] == n
    # event 0 starts and ends, event 1 starts and ends: 4 transitions
    assert counts[MCAP_EVENTS_TOPIC] == 4
    for schema, ch, _ in msgs:
        assert schema.encoding == "jsonschema" and ch.message_encoding == "json"
    states = [(m, json.loads(m.data)) for _, ch, m in msgs if ch.topic == "/plant/state"]
    for i, (m, d) in enumerate(states):
        assert m.log_time == round(i * DT * 1e9)
        assert d["theta"] == tr["theta"][i]
        assert d["theta_deg"] == pytest.approx(math.degrees(tr["theta"][i]))
    timing = [json.loads(m.data) for _, ch, m in msgs if ch.topic == "/timing"]
    assert timing[1]["lateness"] is None  # NaN -> null (not measured)
    ev = [json.loads(m.data) for _, ch, m in msgs if ch.topic == MCAP_EVENTS_TOPIC]
    assert [(e["index"], e["phase"]) for e in ev] == [
        (0, "start"),
        (0, "end"),
        (1, "start"),
        (1, "end"),
    ]
    assert ev[0]["t"] == pytest.approx(10 * DT) and ev[2]["info"] == {"kind": "step"}
