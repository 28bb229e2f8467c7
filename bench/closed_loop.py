"""Closed-loop tuning bench: the real firmware runtime (host build, ctypes) on the plant.

Every period the plant's raw readings go to the runtime as a SENSOR frame (the real
codec), the runtime's measurement stage and control law run exactly as on the robot,
and the duty it answers is held for the next period (the loops' ZOH rule,
hil/loop/common.py). One JSON line per run:

    {"law", "sensors", "seed", "case", "fell", "t_fell", "rmse_deg", "lean_max_deg",
     "wheel_peak_rad_s", "wheel_end_rad_s", "sat_fraction", ...}

Usage:
    .venv/bin/python bench/closed_loop.py                       # 5 laws, rig-like, balance
    .venv/bin/python bench/closed_loop.py --case push --seeds 1 2 3
    .venv/bin/python bench/closed_loop.py --laws ribtc --set 213=0 --set 214=0 --duration 150
    .venv/bin/python bench/closed_loop.py --uncertainty 0.2      # ±20 % mass, inertia, K_t

`--set INDEX=VALUE` sends CONFIG SET_PARAM (law indices < 200, tau_max 200, runtime
210-216: docs/firmware.md); `--param NAME=VALUE` resolves NAME through the law's
parameter table (hil.controllers).
"""

from __future__ import annotations

import argparse
import ctypes
import itertools
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.controllers import controller  # noqa: E402
from hil.protocol import Ack, Actuator, Config, ConfigOp, Sensor, StreamDecoder, encode  # noqa: E402
from plant_emulator import Plant, PlantParams, events  # noqa: E402

LAWS = ("pid", "fuzzy", "tsfuzzy", "elman", "ribtc")
LIB = ROOT / "firmware" / "build" / "libbicycle_core.so"
DEG = math.pi / 180


class Runtime:
    """The firmware runtime in-process (firmware/runtime/host_shim.c)."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self._lib = lib
        self._buf = ctypes.create_string_buffer(lib.host_rig_size())
        self._out = ctypes.create_string_buffer(4096)
        self._dl, self._dd = ctypes.c_int16(), ctypes.c_int16()
        self.dec = StreamDecoder()
        lib.host_rig_init(self._buf, 1)
        self.take()
        self._token = 0

    def rx(self, frame: bytes) -> None:
        self._lib.host_rig_rx(self._buf, frame, len(frame))

    def take(self) -> list[object]:
        n = self._lib.host_rig_take(self._buf, self._out, len(self._out))
        return list(self.dec.feed(self._out.raw[:n]))

    def config(self, op: int, index: int = 0, value: float = 0.0) -> None:
        self._token = (self._token + 1) & 0xFF
        self.rx(encode(Config(self._token, op, index, value)))
        acks = [m for m in self.take() if isinstance(m, Ack)]
        if not acks or not acks[-1].ok:
            raise SystemExit(f"CONFIG op={op} index={index} value={value}: refused {acks}")

    def period(self) -> tuple[int, int]:
        self._lib.host_rig_period(self._buf, ctypes.byref(self._dl), ctypes.byref(self._dd))
        return self._dl.value, self._dd.value


def load_lib(path: Path = LIB) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    lib.host_rig_size.restype = ctypes.c_size_t
    lib.host_rig_take.restype = ctypes.c_uint16
    lib.host_rig_rx.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_uint16]
    lib.host_rig_take.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint16]
    return lib


def sensor_msg(seq: int, r: object) -> bytes:
    return encode(
        Sensor(
            seq & 0xFFFF,
            max(-32768, min(32767, r.incl_raw)),  # type: ignore[attr-defined]
            max(-32768, min(32767, r.gyro_raw)),  # type: ignore[attr-defined]
            r.enc_raw,  # type: ignore[attr-defined]
            0.0,
            0,
            r.flywheel_enc_raw,  # type: ignore[attr-defined]
        )
    )


def perturbed(scale: dict[str, float]) -> PlantParams:
    base = PlantParams()
    b, m = base.body, base.motor
    return PlantParams(
        body={
            "m_G": b.m_G * scale.get("mass", 1.0),
            "I_G": b.I_G * scale.get("inertia", 1.0),
            "I_F": b.I_F * scale.get("inertia", 1.0),
        },
        motor={"K_t": m.K_t * scale.get("kt", 1.0), "K_e": m.K_e * scale.get("kt", 1.0)},
    )


def run(
    lib: ctypes.CDLL,
    law: str,
    sensors: str,
    seed: int,
    case: str,
    duration: float,
    sets: Sequence[tuple[int, float]],
    params: PlantParams | None = None,
) -> dict[str, object]:
    evs = []
    theta0 = 1.5 * DEG
    if case == "push":  # hil/scenarios/lateral_disturbance.yaml
        theta0 = 0.0
        evs = [events.LateralPush(start=11.0, magnitude=7.0, duration=0.05)]
    plant = Plant(params=params, sensors=sensors, seed=seed, events=evs)
    plant.reset(theta0=theta0)
    rt = Runtime(lib)
    info = controller(law)
    rt.config(ConfigOp.SELECT_CONTROLLER, info.id)
    for idx, val in sets:
        rt.config(ConfigOp.SET_PARAM, idx, val)
    rt.rx(sensor_msg(0, plant.sensor_readings()))
    rt.config(ConfigOp.ARM)
    n = round(duration / plant.params.dt)
    duty = 0.0
    lean = np.empty(n)
    wheel = np.empty(n)
    sat = 0
    fell_t = None
    for k in range(n):
        rt.rx(sensor_msg(k + 1, plant.sensor_readings()))
        dl, _ = rt.period()
        for m in rt.take():
            if isinstance(m, Actuator) and m.status & 0x0002:
                fell_t = fell_t if fell_t is not None else plant.t
        s = plant.step(duty)
        duty = dl / 255.0  # applied from the next period on
        sat += abs(dl) >= 255
        lean[k], wheel[k] = s.theta, s.phi_dot
        if s.fallen:
            fell_t = s.t
            lean, wheel = lean[: k + 1], wheel[: k + 1]
            break
    # Lean RMSE about zero, sampled every 5 ms like the paper's N = 4000 over 20 s.
    rmse = math.sqrt(float(np.mean(lean[::3] ** 2)))
    out: dict[str, object] = {
        "law": law,
        "sensors": sensors,
        "seed": seed,
        "case": case,
        "fell": fell_t is not None,
        "t_fell": fell_t,
        "rmse_deg": round(math.degrees(rmse), 4),
        "lean_max_deg": round(math.degrees(float(np.max(np.abs(lean)))), 3),
        "wheel_peak_rad_s": round(float(np.max(np.abs(wheel))), 2),
        "wheel_end_rad_s": round(float(wheel[-1]), 2),
        "sat_fraction": round(sat / len(lean), 4),
    }
    if case == "push" and fell_t is None and len(lean) > int(11.0 / plant.params.dt):
        i0 = int(11.0 / plant.params.dt)
        after = np.abs(lean[i0:])
        out["push_peak_deg"] = round(math.degrees(float(after.max())), 3)
        # Back to stable: last time |lean| left 0.25° after the push.
        out_band = np.nonzero(after > 0.25 * DEG)[0]
        out["recovery_s"] = (
            round(float(out_band[-1] + 1) * plant.params.dt, 3) if out_band.size else 0.0
        )
    return out


def parse_kv(items: Sequence[str], law: str) -> list[tuple[int, float]]:
    out = []
    for it in items:
        k, sep, v = it.partition("=")
        if not sep:
            raise SystemExit(f"--set/--param {it!r}: want KEY=VALUE")
        if k.isdigit():
            out.append((int(k), float(v)))
        else:
            table = controller(law).params
            if k not in table:
                raise SystemExit(f"--param {k!r}: {law} has {sorted(table)}")
            out.append((table[k], float(v)))
    return out


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    ap.add_argument("--sensors", nargs="+", default=["rig-like"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--case", choices=("balance", "push"), default="balance")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--set", action="append", default=[], help="INDEX=VALUE (SET_PARAM)")
    ap.add_argument("--param", action="append", default=[], help="NAME=VALUE of the law")
    ap.add_argument(
        "--uncertainty",
        type=float,
        default=0.0,
        help="also run every ±FRACTION combination of mass, inertia and K_t",
    )
    ap.add_argument("--lib", type=Path, default=LIB, help="host build of the firmware core")
    a = ap.parse_args(argv)
    os.environ["BICYCLE_CORE_LIB"] = str(a.lib)  # hil.controllers reads the same build
    lib = load_lib(a.lib)
    scales: list[dict[str, float]] = [{}]
    if a.uncertainty:
        u = a.uncertainty
        scales = [
            {"mass": m, "inertia": i, "kt": t}
            for m, i, t in itertools.product((1 - u, 1 + u), repeat=3)
        ]
    for law, sens, seed, sc in itertools.product(a.laws, a.sensors, a.seeds, scales):
        sets = parse_kv(a.set, law) + parse_kv(a.param, law)
        r = run(lib, law, sens, seed, a.case, a.duration, sets, perturbed(sc) if sc else None)
        if sc:
            r["scale"] = sc
        print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
