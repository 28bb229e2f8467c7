"""Bit-exact regression record of the fixed-point RIBTC (libbicycle_core.so).

`record(lib, split)` runs four configurations (simulation/experimental set,
amortised/every period) over one seeded input sequence (a decaying oscillation, then
alternating extremes that drive every saturation and the table-reciprocal path) and
returns, per configuration, the float32 bit patterns of every τ_F and of the final
network. ``ribtc_golden.json`` holds what the combined step of commit 384adc4
(ctl_step doing output and adaptation in one call) produced; the test replays the
split step (ctl_step, then ctl_adapt) and the lazy form (ctl_step alone) against it,
so the split and the exact rewrites of the adaptation are proven bit-identical.

Regenerate only from a build whose arithmetic is meant to change:
    .venv/bin/python -m tests.firmware.reference.ribtc_golden LIB.so > ribtc_golden.json
"""

from __future__ import annotations

import ctypes
import json
import struct
import sys

import numpy as np

CTL_RIBTC = 4
STEPS = 400
CONFIGS = {
    "exp_amortised": (1, 1),
    "exp_every": (1, 0),
    "sim_amortised": (0, 1),
    "sim_every": (0, 0),
}


class Meas(ctypes.Structure):
    _fields_ = [
        ("theta", ctypes.c_float),
        ("theta_dot", ctypes.c_float),
        ("theta_ref", ctypes.c_float),
    ]


def inputs() -> np.ndarray:
    """(STEPS, 3) float32 θ, θ̇, θ_ref: seeded, the same for every configuration."""
    rng = np.random.default_rng(20240517)
    n = np.arange(STEPS)
    t = n * 0.003
    a = 0.004 * np.exp(-t / 0.5)
    th = a * np.sin(6.0 * t) + rng.normal(0.0, 0.0005, STEPS)
    dth = a * 6.0 * np.cos(6.0 * t) + rng.normal(0.0, 0.01, STEPS)
    ref = np.zeros(STEPS)
    ext = n >= 3 * STEPS // 4
    sg = np.where(n % 2 == 1, 1.0, -1.0)
    th[ext] = (sg * np.where(n & 2, 0.6, 0.05))[ext]
    dth[ext] = (sg * np.where(n & 4, 6.0, -0.5))[ext]
    ref[ext] = np.where(n & 8, 0.02, 0.0)[ext]
    return np.stack([th, dth, ref], axis=1).astype(np.float32)


def _bits(x: float) -> str:
    return struct.pack("<f", x).hex()


def record(lib: ctypes.CDLL, mode: str) -> dict[str, dict[str, list[str]]]:
    """mode "combined": ctl_step only, on a build without ctl_adapt; "split": ctl_step
    then ctl_adapt every period; "lazy": ctl_step only (each call first applies the
    previous period's pending adaptation), one ctl_adapt after the last step."""
    lib.ctl_sizeof.restype = ctypes.c_uint16
    lib.ctl_step.restype = ctypes.c_float
    lib.ctl_step.argtypes = [ctypes.c_void_p, ctypes.POINTER(Meas)]
    lib.ctl_init.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.ctl_set_param.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_float]
    f32p = ctypes.POINTER(ctypes.c_float)
    lib.ctl_ribtc_get.argtypes = [ctypes.c_void_p, f32p, f32p, f32p, f32p, f32p]
    if mode != "combined":
        lib.ctl_adapt.argtypes = [ctypes.c_void_p]
    seq = inputs()
    out: dict[str, dict[str, list[str]]] = {}
    for name, (set_index, amortise) in CONFIGS.items():
        buf = ctypes.create_string_buffer(lib.ctl_sizeof())
        lib.ctl_init(buf, CTL_RIBTC)
        assert lib.ctl_set_param(buf, 8, float(set_index)) == 0
        assert lib.ctl_set_param(buf, 10, float(amortise)) == 0
        taus = []
        for th, dth, ref in seq:
            taus.append(_bits(lib.ctl_step(buf, ctypes.byref(Meas(th, dth, ref)))))
            if mode == "split":
                lib.ctl_adapt(buf)
        if mode == "lazy":
            lib.ctl_adapt(buf)
        arrays = [(ctypes.c_float * k)() for k in (24, 16, 16, 16)]
        yp = ctypes.c_float()
        lib.ctl_ribtc_get(buf, *arrays, ctypes.byref(yp))
        net = [_bits(x) for a in arrays for x in a] + [_bits(yp.value)]
        out[name] = {"tau": taus, "network": net}
    return out


if __name__ == "__main__":
    json.dump(record(ctypes.CDLL(sys.argv[1]), "combined"), sys.stdout, indent=0)
    sys.stdout.write("\n")
