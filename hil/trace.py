"""Run traces: one row per control tick, the columns of `docs/trace.md`.

A `Trace` is immutable data (equal-length numpy columns + a metadata dict). The real-time
loop fills a `TraceBuilder` one tick at a time; the builder writes each tick into a
preallocated structured buffer with a single numpy call, so appending stays at a few
microseconds whatever the run length (see `bench/trace_append.py`).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np


@dataclass(frozen=True)
class ColumnSpec:
    name: str
    dtype: str
    unit: str
    fill: float | int  # value of a tick that did not report this column
    meaning: str


# Order is part of the format: the digest, the npz and the CSV all use it.
COLUMNS: tuple[ColumnSpec, ...] = (
    ColumnSpec("t", "f8", "s", math.nan, "plant time at the start of the tick"),
    ColumnSpec("seq", "i8", "-", -1, "SENSOR frame sequence number sent this tick"),
    ColumnSpec("theta", "f8", "rad", math.nan, "true body lean"),
    ColumnSpec("theta_dot", "f8", "rad/s", math.nan, "true lean rate"),
    ColumnSpec("phi_dot", "f8", "rad/s", math.nan, "flywheel speed relative to the body"),
    ColumnSpec("x", "f8", "m", math.nan, "drive (forward) position"),
    ColumnSpec("x_dot", "f8", "m/s", math.nan, "drive speed"),
    ColumnSpec("i_motor", "f8", "A", math.nan, "flywheel motor current"),
    ColumnSpec("tau_wheel", "f8", "N*m", math.nan, "torque delivered to the flywheel"),
    ColumnSpec("theta_ref", "f8", "rad", 0.0, "lean setpoint"),
    ColumnSpec("x_ref", "f8", "m", 0.0, "drive position reference"),
    ColumnSpec("incl_raw", "i8", "count", 0, "inclinometer raw reading sent"),
    ColumnSpec("gyro_raw", "i8", "count", 0, "gyroscope raw reading sent"),
    ColumnSpec("enc_raw", "i8", "count", 0, "drive encoder raw count sent"),
    ColumnSpec("duty_lean", "f8", "-", 0.0, "flywheel duty applied this tick, [-1, 1]"),
    ColumnSpec("duty_drive", "f8", "-", 0.0, "drive duty applied this tick, [-1, 1]"),
    ColumnSpec("sat", "i8", "bitmask", 0, "1 duty, 2 current limit, 4 flywheel speed, 8 drive"),
    ColumnSpec("fallen", "i8", "bool", 0, "1 once the robot is lying down (terminal)"),
    ColumnSpec(
        "fw_cycles", "i8", "cycles", -1, "firmware busy cycles of its previous period (ACTUATOR)"
    ),
    ColumnSpec("fw_status", "i8", "bitmask", 0, "firmware status flags from the ACTUATOR frame"),
    ColumnSpec("lateness", "f8", "s", math.nan, "host tick wake-up lateness (wall clock)"),
    ColumnSpec("rtt", "f8", "s", math.nan, "SENSOR->ACTUATOR round trip"),
    ColumnSpec("deadline_miss", "i8", "bool", 0, "1 when no ACTUATOR answered in time"),
    ColumnSpec("bad_frames", "i8", "count", 0, "cumulative malformed frames seen by the host"),
    ColumnSpec("event", "i8", "index", -1, "index of the active disturbance event, -1 none"),
)
COLUMN_NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
SPECS: dict[str, ColumnSpec] = {c.name: c for c in COLUMNS}
_ROW_DTYPE = np.dtype([(c.name, c.dtype) for c in COLUMNS])

SAT_DUTY = 1
SAT_CURRENT = 2
SAT_FLYWHEEL_SPEED = 4
SAT_DRIVE = 8

TRACE_FILE = "trace.npz"
META_FILE = "run.json"
FORMAT_VERSION = 1


class TraceError(ValueError):
    """A trace (or a file that should hold one) does not follow `docs/trace.md`."""


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "model_dump"):  # pydantic models (scenario, verdict)
        return obj.model_dump(mode="json")
    raise TypeError(f"trace meta: value of type {type(obj).__name__} is not JSON-serialisable")


class Trace:
    """Equal-length columns named and typed as in `COLUMNS`, plus run metadata.

    Every documented column must be present (a builder fills the ones a back-end cannot
    measure with their documented fill value, e.g. NaN lateness in lockstep).
    """

    columns: dict[str, np.ndarray]
    meta: dict[str, Any]

    def __init__(self, columns: Mapping[str, Any], meta: Mapping[str, Any] | None = None):
        unknown = sorted(set(columns) - set(COLUMN_NAMES))
        if unknown:
            raise TraceError(f"unknown trace column(s): {', '.join(unknown)}")
        missing = [n for n in COLUMN_NAMES if n not in columns]
        if missing:
            raise TraceError(f"missing trace column(s): {', '.join(missing)}")
        cols: dict[str, np.ndarray] = {}
        length: int | None = None
        for spec in COLUMNS:
            arr = np.asarray(columns[spec.name])
            if arr.ndim != 1:
                raise TraceError(f"column {spec.name!r}: expected 1-D, got shape {arr.shape}")
            want = np.dtype(spec.dtype)
            if arr.dtype != want:
                if arr.size and not np.can_cast(arr.dtype, want, casting="same_kind"):
                    raise TraceError(f"column {spec.name!r}: dtype {arr.dtype} is not {want}")
                arr = arr.astype(want)
            if length is None:
                length = arr.shape[0]
            elif arr.shape[0] != length:
                raise TraceError(
                    f"column {spec.name!r}: length {arr.shape[0]} differs from 't' ({length})"
                )
            if arr.flags.writeable:
                # Own a frozen copy: freezing the caller's array in place would surprise them.
                arr = arr.copy()
            arr = np.ascontiguousarray(arr)
            arr.setflags(write=False)
            cols[spec.name] = arr
        self.columns = cols
        self.meta = dict(meta or {})

    # -- construction -------------------------------------------------------------------
    @classmethod
    def empty(cls, meta: Mapping[str, Any] | None = None) -> Trace:
        return cls({c.name: np.empty(0, c.dtype) for c in COLUMNS}, meta)

    @classmethod
    def from_rows(
        cls, rows: Iterable[Mapping[str, Any]], meta: Mapping[str, Any] | None = None
    ) -> Trace:
        builder = TraceBuilder(meta=meta)
        for row in rows:
            builder.append(**row)
        return builder.build()

    # -- access -------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.columns["t"].shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"no trace column {name!r}") from None

    @property
    def events(self) -> list[dict[str, Any]]:
        """Disturbance events as listed in `meta['events']` (may be empty)."""
        return list(self.meta.get("events") or [])

    def digest(self) -> str:
        """SHA-256 over column names, dtypes, lengths and bytes in `COLUMNS` order.

        The metadata is left out on purpose: it holds wall-clock start times and versions,
        while the digest must match for two lockstep runs of the same seed.
        """
        h = hashlib.sha256()
        h.update(f"bicycle-hil trace v{FORMAT_VERSION}\n".encode())
        for name in COLUMN_NAMES:
            arr = self.columns[name]
            le = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
            h.update(f"{name}:{le.dtype.str}:{le.shape[0]}\n".encode())
            h.update(np.ascontiguousarray(le).tobytes())
        return h.hexdigest()

    # -- persistence --------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write `trace.npz` (uncompressed, exact bits) and `run.json` into `directory`."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = dict(self.meta)
        meta["trace_format"] = FORMAT_VERSION
        meta["ticks"] = len(self)
        meta["digest"] = self.digest()
        text = json.dumps(meta, indent=2, sort_keys=True, default=_json_default, allow_nan=True)
        with open(d / TRACE_FILE, "wb") as f:
            np.savez(f, **self.columns)
        (d / META_FILE).write_text(text + "\n", encoding="utf-8")
        return d

    @classmethod
    def load(cls, directory: str | Path) -> Trace:
        d = Path(directory)
        npz_path = d / TRACE_FILE
        if not npz_path.is_file():
            raise TraceError(f"{npz_path}: no trace file")
        with np.load(npz_path, allow_pickle=False) as npz:
            cols = {name: npz[name] for name in npz.files}
        meta_path = d / META_FILE
        meta: dict[str, Any] = {}
        if meta_path.is_file():
            try:
                meta = json.loads(meta_path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise TraceError(f"{meta_path}: invalid JSON ({exc})") from exc
        trace = cls(cols, meta)
        stored = meta.get("digest")
        if stored is not None and stored != trace.digest():
            raise TraceError(f"{npz_path}: digest does not match run.json (file altered?)")
        return trace

    # -- exports ------------------------------------------------------------------------
    def to_csv(self, path: str | Path) -> Path:
        """One header row of column names, then one row per tick (floats round-trip)."""
        p = Path(path)
        lists = [self.columns[n].tolist() for n in COLUMN_NAMES]
        with open(p, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(COLUMN_NAMES)
            w.writerows(zip(*lists, strict=True))
        return p

    def to_mcap(self, path: str | Path) -> Path:
        """Foxglove-ready MCAP: JSON messages, one JSON schema per channel, log time =
        plant time in ns. NaN (not measured) becomes JSON null."""
        return _write_mcap(self, Path(path))

    def __repr__(self) -> str:
        return f"Trace(ticks={len(self)}, meta_keys={sorted(self.meta)})"


class TraceBuilder:
    """Appends one tick at a time into a preallocated buffer that doubles when full."""

    _DEFAULT_ROW: ClassVar[tuple[Any, ...]] = tuple(c.fill for c in COLUMNS)
    _INDEX: ClassVar[dict[str, int]] = {n: i for i, n in enumerate(COLUMN_NAMES)}

    def __init__(self, capacity: int = 16384, meta: Mapping[str, Any] | None = None):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._buf = np.empty(capacity, dtype=_ROW_DTYPE)
        self._n = 0
        self.meta: dict[str, Any] = dict(meta or {})

    def __len__(self) -> int:
        return self._n

    def _grow(self) -> None:
        new = np.empty(2 * self._buf.shape[0], dtype=_ROW_DTYPE)
        new[: self._n] = self._buf[: self._n]
        self._buf = new

    def append_row(self, row: tuple[Any, ...]) -> None:
        """Fastest path: a tuple with one value per column in `COLUMN_NAMES` order."""
        if self._n == self._buf.shape[0]:
            self._grow()
        self._buf[self._n] = row
        self._n += 1

    def extend_columns(self, columns: Mapping[str, Any]) -> None:
        """Many ticks at once: one equal-length 1-D array per column of `COLUMN_NAMES`
        (the batched lockstep loop fills its runs' traces column-wise)."""
        missing = [n for n in COLUMN_NAMES if n not in columns]
        if missing:
            raise TraceError(f"missing trace column(s): {', '.join(missing)}")
        n = len(columns["t"])
        while self._n + n > self._buf.shape[0]:
            self._grow()
        part = self._buf[self._n : self._n + n]
        for name in COLUMN_NAMES:
            col = columns[name]
            if len(col) != n:
                raise TraceError(f"column {name!r}: length {len(col)} differs from 't' ({n})")
            part[name] = col
        self._n += n

    @classmethod
    def split_columns(
        cls,
        columns: dict[str, np.ndarray],
        lengths: Sequence[int],
        common: Mapping[str, np.ndarray] | None = None,
    ) -> list[TraceBuilder]:
        """One builder per run of runs stored side by side: `columns[name][k, j]` is tick
        k of run j, which has `lengths[j]` ticks (the batched lockstep loop's layout);
        `common[name][k]`: a column the same for every run. Each column is transposed
        once (and dropped from `columns`, so the batch is not held twice); the builders
        hold slices of the result, no per-row copy."""
        shared = dict(common or {})
        by_run: dict[str, np.ndarray] = {}
        for name in COLUMN_NAMES:
            if name not in shared:
                by_run[name] = np.ascontiguousarray(columns.pop(name).T)
        out: list[TraceBuilder] = []
        for j, n in enumerate(int(x) for x in lengths):
            cols = {name: a[:n] for name, a in shared.items()}
            cols.update({name: a[j, :n] for name, a in by_run.items()})
            out.append(_ColumnsBuilder(cols, n))
        return out

    def append(self, **values: Any) -> None:
        """One tick by column name; columns not given take their documented fill value."""
        row = list(self._DEFAULT_ROW)
        index = self._INDEX
        try:
            for k, v in values.items():
                row[index[k]] = v
        except KeyError as exc:
            raise TraceError(f"unknown trace column {exc.args[0]!r}") from None
        self.append_row(tuple(row))

    def build(self, meta: Mapping[str, Any] | None = None) -> Trace:
        """The ticks so far as a `Trace` (works mid-run: a partial trace is a trace)."""
        merged = {**self.meta, **(meta or {})}
        part = self._buf[: self._n]
        return Trace({n: part[n].copy() for n in COLUMN_NAMES}, merged)


class _ColumnsBuilder(TraceBuilder):
    """A builder over finished columns (`TraceBuilder.split_columns`): `build` copies
    them into the Trace; appending first moves them into a row buffer."""

    def __init__(self, columns: dict[str, np.ndarray], n: int) -> None:
        self._cols: dict[str, np.ndarray] | None = columns
        self._n = n
        self.meta = {}

    def _rows(self) -> None:
        if self._cols is not None:
            cols, self._cols = self._cols, None
            self._buf = np.empty(max(self._n, 1), dtype=_ROW_DTYPE)
            for name in COLUMN_NAMES:
                self._buf[name][: self._n] = cols[name]

    def append_row(self, row: tuple[Any, ...]) -> None:
        self._rows()
        super().append_row(row)

    def extend_columns(self, columns: Mapping[str, Any]) -> None:
        self._rows()
        super().extend_columns(columns)

    def build(self, meta: Mapping[str, Any] | None = None) -> Trace:
        if self._cols is None:
            return super().build(meta)
        return Trace(self._cols, {**self.meta, **(meta or {})})


# -- MCAP -----------------------------------------------------------------------------------

# topic -> (schema name, columns). Every tick gives one message on each of these.
MCAP_TICK_CHANNELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "/plant/state": (
        "bicycle_hil.PlantState",
        (
            "t",
            "theta",
            "theta_dot",
            "phi_dot",
            "x",
            "x_dot",
            "i_motor",
            "tau_wheel",
            "theta_ref",
            "x_ref",
            "fallen",
        ),
    ),
    "/sensors/raw": ("bicycle_hil.SensorsRaw", ("seq", "incl_raw", "gyro_raw", "enc_raw")),
    "/actuator": ("bicycle_hil.Actuator", ("duty_lean", "duty_drive", "sat", "fw_status")),
    "/timing": (
        "bicycle_hil.Timing",
        ("fw_cycles", "lateness", "rtt", "deadline_miss", "bad_frames", "event"),
    ),
}
MCAP_EVENTS_TOPIC = "/events"
_DEG = 180.0 / math.pi


def _json_schema(title: str, fields: dict[str, tuple[str, str]]) -> bytes:
    props = {
        name: {"type": [jtype, "null"] if jtype == "number" else jtype, "description": desc}
        for name, (jtype, desc) in fields.items()
    }
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def _field_types(names: tuple[str, ...]) -> dict[str, tuple[str, str]]:
    out = {}
    for n in names:
        spec = SPECS[n]
        jtype = "number" if spec.dtype == "f8" else "integer"
        out[n] = (jtype, f"{spec.meaning} [{spec.unit}]")
    return out


def event_transitions(event: np.ndarray) -> list[tuple[int, int, str]]:
    """(tick index, event index, "start"|"end") each time the `event` column changes."""
    out: list[tuple[int, int, str]] = []
    prev = -1
    for i in np.flatnonzero(np.diff(event, prepend=-1) != 0).tolist():
        cur = int(event[i])
        if prev >= 0:
            out.append((i, prev, "end"))
        if cur >= 0:
            out.append((i, cur, "start"))
        prev = cur
    return out


def _write_mcap(trace: Trace, path: Path) -> Path:
    from mcap.writer import CompressionType, Writer

    n = len(trace)
    t = trace["t"]
    if n and not (np.all(np.isfinite(t)) and t[0] >= 0.0):
        raise TraceError("column 't': MCAP log times need finite, non-negative plant times")
    log_ns = np.rint(t * 1e9).astype(np.int64).tolist() if n else []
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="bicycle-hil")
        meta_strs = {
            k: v if isinstance(v, str) else json.dumps(v, default=_json_default)
            for k, v in trace.meta.items()
        }
        w.add_metadata("run", meta_strs)
        channels: list[tuple[int, tuple[str, ...], bool]] = []
        for topic, (schema_name, names) in MCAP_TICK_CHANNELS.items():
            fields = _field_types(names)
            with_deg = topic == "/plant/state"
            if with_deg:
                # Degrees ride along because every plot a human reads is in degrees.
                fields["theta_deg"] = ("number", "true body lean [deg]")
                fields["theta_dot_deg_s"] = ("number", "true lean rate [deg/s]")
            sid = w.register_schema(
                name=schema_name, encoding="jsonschema", data=_json_schema(schema_name, fields)
            )
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            channels.append((cid, names, with_deg))
        ev_fields = {
            "index": ("integer", "event index (row of meta.events)"),
            "phase": ("string", "start or end"),
            "t": ("number", "plant time [s]"),
            "info": ("object", "the event as listed in meta.events"),
        }
        ev_sid = w.register_schema(
            name="bicycle_hil.Event",
            encoding="jsonschema",
            data=_json_schema("bicycle_hil.Event", ev_fields),
        )
        ev_cid = w.register_channel(
            topic=MCAP_EVENTS_TOPIC, message_encoding="json", schema_id=ev_sid
        )

        lists = {name: trace[name].tolist() for name in COLUMN_NAMES}
        for cid, names, with_deg in channels:
            cols = [lists[nm] for nm in names]
            for i in range(n):
                msg = {
                    nm: (None if isinstance(v, float) and v != v else v)
                    for nm, v in zip(names, (c[i] for c in cols), strict=True)
                }
                if with_deg:
                    th, thd = lists["theta"][i], lists["theta_dot"][i]
                    msg["theta_deg"] = None if th != th else th * _DEG
                    msg["theta_dot_deg_s"] = None if thd != thd else thd * _DEG
                w.add_message(
                    channel_id=cid,
                    log_time=log_ns[i],
                    publish_time=log_ns[i],
                    sequence=i,
                    data=json.dumps(msg).encode(),
                )
        listed = trace.events
        for seq, (i, k, phase) in enumerate(event_transitions(trace["event"])):
            info = listed[k] if 0 <= k < len(listed) else {}
            msg = {"index": k, "phase": phase, "t": lists["t"][i], "info": info}
            w.add_message(
                channel_id=ev_cid,
                log_time=log_ns[i],
                publish_time=log_ns[i],
                sequence=seq,
                data=json.dumps(msg, default=_json_default).encode(),
            )
        w.finish()
    return path
