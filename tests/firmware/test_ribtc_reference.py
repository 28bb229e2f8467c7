"""A single fixed-point RIBTC step (libbicycle_core.so) against the float64 reference.

Tolerances (docs/controllers.md, "Accuracy of one step"): inputs are rounded to
Q2.13 (±6.1e-5), the forward pass reads q truncated to Q5.10 (≤ 9.8e-4), b comes
from the exp table (≤ 2 LSB of Q1.15) and 1/v is held in Q6.9; summed over 8 fields
with the simulation set this bounds |Δτ| by ~0.03 N·m. The adaptation step is
compared as a vector: the learning-rate scalar is int16 and the gradients Q6.9, so
the C step agrees within 1 % of the reference step's norm plus 8 storage LSB
(measured: ≤ 0.3 %; |Δτ| ≤ 0.019 N·m over 150 random cases).
"""

from __future__ import annotations

import ctypes
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from reference import ribtc_golden
from reference.ribtc_golden import Meas  # one ctypes type: record() sets argtypes too
from reference.ribtc_ref import RibtcParams, simulation_set, step

LIB = Path(__file__).resolve().parents[2] / "firmware" / "build" / "libbicycle_core.so"
GOLDEN = Path(__file__).resolve().parent / "reference" / "ribtc_golden.json"
CTL_RIBTC = 4
TAU_TOL = 0.03  # N·m
STEP_REL_TOL = 0.01


F32P = ctypes.POINTER(ctypes.c_float)


@pytest.fixture(scope="module")
def lib() -> ctypes.CDLL:
    if not LIB.exists():
        pytest.fail(f"{LIB} missing: run `make -C firmware host` first")
    so = ctypes.CDLL(str(LIB))
    so.ctl_sizeof.restype = ctypes.c_uint16
    so.ctl_step.restype = ctypes.c_float
    so.ctl_step.argtypes = [ctypes.c_void_p, ctypes.POINTER(Meas)]
    so.ctl_adapt.argtypes = [ctypes.c_void_p]
    so.ctl_init.argtypes = [ctypes.c_void_p, ctypes.c_int]
    so.ctl_set_param.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_float]
    so.ctl_ribtc_get.argtypes = [ctypes.c_void_p, F32P, F32P, F32P, F32P, F32P]
    so.ctl_ribtc_set.argtypes = [ctypes.c_void_p, F32P, F32P, F32P, F32P, ctypes.c_float]
    return so


def _arr(a: np.ndarray) -> ctypes.Array:
    flat = np.ascontiguousarray(a, dtype=np.float32).ravel()
    return (ctypes.c_float * flat.size)(*flat)


def _get(lib: ctypes.CDLL, buf: ctypes.Array) -> RibtcParams:
    q, m, v, r = (
        (ctypes.c_float * 24)(),
        (ctypes.c_float * 16)(),
        (ctypes.c_float * 16)(),
        (ctypes.c_float * 16)(),
    )
    yp = ctypes.c_float()
    lib.ctl_ribtc_get(buf, q, m, v, r, ctypes.byref(yp))
    return RibtcParams(
        q=np.array(q).reshape(8, 3),
        m=np.array(m).reshape(2, 8),
        v=np.array(v).reshape(2, 8),
        r=np.array(r).reshape(2, 8),
        y_prev=yp.value,
    )


def _controller(lib: ctypes.CDLL, p: RibtcParams, adapt: int, amortise: int = 0) -> ctypes.Array:
    """A RIBTC with the simulation set's constants (k1, δ, U = 1, as RibtcParams)."""
    buf = ctypes.create_string_buffer(lib.ctl_sizeof())
    lib.ctl_init(buf, CTL_RIBTC)
    assert lib.ctl_set_param(buf, 8, 0.0) == 0  # the firmware default is the experimental set
    assert lib.ctl_set_param(buf, 9, float(adapt)) == 0
    assert lib.ctl_set_param(buf, 10, float(amortise)) == 0
    lib.ctl_ribtc_set(buf, _arr(p.q), _arr(p.m), _arr(p.v), _arr(p.r), p.y_prev)
    return buf


def _perturbed(seed: int) -> RibtcParams:
    rng = np.random.default_rng(seed)
    p = simulation_set()
    p.q = p.q + rng.normal(0.0, 0.5, p.q.shape)
    p.m = p.m + rng.normal(0.0, 0.02, p.m.shape)
    p.v = p.v * rng.uniform(0.7, 1.3, p.v.shape)
    p.r = p.r * rng.uniform(0.5, 1.5, p.r.shape)
    p.y_prev = float(rng.uniform(-3.0, 3.0))
    return p


CASES = [(0.026, 0.0), (-0.01, 0.3), (0.05, -0.8), (0.0, 0.0), (0.003, 0.05)]


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize(("theta", "theta_dot"), CASES)
def test_single_step_torque_matches_reference(
    lib: ctypes.CDLL, seed: int, theta: float, theta_dot: float
) -> None:
    buf = _controller(lib, _perturbed(seed), adapt=0)
    quantised = _get(lib, buf)  # the reference starts from the C's stored values
    tau_c = lib.ctl_step(buf, ctypes.byref(Meas(theta, theta_dot, 0.0)))
    ref = step(quantised, theta, theta_dot)
    tau_ref = float(np.clip(ref.tau, -5.6, 5.6))
    assert abs(tau_c - tau_ref) <= TAU_TOL, (tau_c, tau_ref)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_single_adaptation_step_matches_reference(lib: ctypes.CDLL, seed: int) -> None:
    buf = _controller(lib, _perturbed(seed), adapt=15)
    before = _get(lib, buf)
    lib.ctl_step(buf, ctypes.byref(Meas(0.02, 0.1, 0.0)))
    held = _get(lib, buf)  # ctl_step is the output phase only
    assert all(np.array_equal(getattr(held, n), getattr(before, n)) for n in LSB)
    lib.ctl_adapt(buf)
    after = _get(lib, buf)
    ref = step(before, 0.02, 0.1).params
    for name in LSB:
        _assert_step_close(name, before, after, ref)


LSB = {"q": 2.0**-26, "m": 2.0**-29, "v": 2.0**-29, "r": 2.0**-34}


def _assert_step_close(
    name: str, before: RibtcParams, after: RibtcParams, ref: RibtcParams
) -> None:
    d_c = getattr(after, name) - getattr(before, name)
    d_ref = getattr(ref, name) - getattr(before, name)
    assert np.linalg.norm(d_ref) > 0.0, name  # the law must actually move
    err = np.linalg.norm(d_c - d_ref)
    tol = STEP_REL_TOL * np.linalg.norm(d_ref) + 8 * LSB[name] * np.sqrt(d_ref.size)
    assert err <= tol, (name, err, np.linalg.norm(d_ref))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_amortised_slots_match_reference_with_longer_step(lib: ctypes.CDLL, seed: int) -> None:
    """Amortised (the default): q every period with dt; m, v, r one per period in
    that order, each with 3·dt; the other two stay put."""
    buf = _controller(lib, _perturbed(seed), adapt=15, amortise=1)
    meas = [(0.02, 0.1), (-0.015, 0.2), (0.01, -0.3)]
    for slot, (theta, theta_dot) in zip(("m", "v", "r"), meas, strict=True):
        before = _get(lib, buf)
        lib.ctl_step(buf, ctypes.byref(Meas(theta, theta_dot, 0.0)))
        lib.ctl_adapt(buf)
        after = _get(lib, buf)
        _assert_step_close("q", before, after, step(before, theta, theta_dot).params)
        long = replace(before, dt=3 * before.dt)
        _assert_step_close(slot, before, after, step(long, theta, theta_dot).params)
        for other in {"m", "v", "r"} - {slot}:
            assert np.array_equal(getattr(after, other), getattr(before, other)), (slot, other)


@pytest.mark.parametrize("mode", ["split", "lazy"])
def test_split_step_is_bit_identical_to_the_combined_step(lib: ctypes.CDLL, mode: str) -> None:
    """ctl_step + ctl_adapt each period (and ctl_step alone, which applies the pending
    update at the next call) against the record of the combined step of 384adc4:
    every τ_F and the final network, bit for bit (reference/ribtc_golden.py)."""
    golden = json.loads(GOLDEN.read_text())
    got = ribtc_golden.record(lib, mode)
    assert got.keys() == golden.keys()
    for name, rec in golden.items():
        bad = [
            i for i, (a, b) in enumerate(zip(got[name]["tau"], rec["tau"], strict=True)) if a != b
        ]
        assert not bad, (name, "first differing step", bad[:3])
        assert got[name]["network"] == rec["network"], name


def test_four_slot_round_robin_moves_one_vector_per_period(lib: ctypes.CDLL) -> None:
    """amortise 2: q, m, v, r in turn, each with 4·dt; the other three stay put."""
    buf = _controller(lib, _perturbed(4), adapt=15, amortise=2)
    meas = [(0.02, 0.1), (-0.015, 0.2), (0.01, -0.3), (0.012, 0.25)]
    for slot, (theta, theta_dot) in zip(("q", "m", "v", "r"), meas, strict=True):
        before = _get(lib, buf)
        lib.ctl_step(buf, ctypes.byref(Meas(theta, theta_dot, 0.0)))
        lib.ctl_adapt(buf)
        after = _get(lib, buf)
        long = replace(before, dt=4 * before.dt)
        _assert_step_close(slot, before, after, step(long, theta, theta_dot).params)
        for other in {"q", "m", "v", "r"} - {slot}:
            assert np.array_equal(getattr(after, other), getattr(before, other)), (slot, other)


SIX_SLOT_MEAS = [
    (0.02, 0.1),
    (-0.015, 0.2),
    (0.01, -0.3),
    (0.012, 0.25),
    (-0.02, 0.15),
    (0.005, -0.2),
]


@pytest.mark.parametrize("seed", [4, 5])
def test_six_slot_split_slots_update_from_their_gradient_period(
    lib: ctypes.CDLL, seed: int
) -> None:
    """amortise 3: q, m, v, v', r, r', each law with 6·dt. v and r are split: the first
    period computes the gradient (and moves nothing), the next applies the step the
    reference takes from the first period's network and measurement."""
    buf = _controller(lib, _perturbed(seed), adapt=15, amortise=3)
    moves = ["q", "m", None, "v", None, "r"]  # the vector each period's adaptation moves
    grad_period: RibtcParams | None = None
    grad_meas = (0.0, 0.0)
    for moved, (theta, theta_dot) in zip(moves, SIX_SLOT_MEAS, strict=True):
        before = _get(lib, buf)
        lib.ctl_step(buf, ctypes.byref(Meas(theta, theta_dot, 0.0)))
        lib.ctl_adapt(buf)
        after = _get(lib, buf)
        if moved is None:  # a first half: remember where the gradient was taken
            grad_period, grad_meas = before, (theta, theta_dot)
        else:
            split = moved in ("v", "r")
            src = grad_period if split else before
            src_meas = grad_meas if split else (theta, theta_dot)
            assert src is not None
            long = replace(src, dt=6 * src.dt)
            _assert_step_close(moved, src, after, step(long, *src_meas).params)
        for other in {"q", "m", "v", "r"} - {moved}:
            assert np.array_equal(getattr(after, other), getattr(before, other)), (moved, other)


def test_six_slot_second_half_is_dropped_after_a_network_set(lib: ctypes.CDLL) -> None:
    """A network set between the halves of a split slot: the stored gradient belongs
    to the old network, so the second half moves nothing; the schedule goes on."""
    buf = _controller(lib, _perturbed(6), adapt=15, amortise=3)
    for theta, theta_dot in SIX_SLOT_MEAS[:3]:  # q, m, then v's first half
        lib.ctl_step(buf, ctypes.byref(Meas(theta, theta_dot, 0.0)))
        lib.ctl_adapt(buf)
    net = _get(lib, buf)
    lib.ctl_ribtc_set(buf, _arr(net.q), _arr(net.m), _arr(net.v), _arr(net.r), net.y_prev)
    before = _get(lib, buf)
    lib.ctl_step(buf, ctypes.byref(Meas(*SIX_SLOT_MEAS[3], 0.0)))
    lib.ctl_adapt(buf)  # v's second half: nothing stored any more
    after = _get(lib, buf)
    for name in ("q", "m", "v", "r"):
        assert np.array_equal(getattr(after, name), getattr(before, name)), name
    for theta, theta_dot in SIX_SLOT_MEAS[4:]:  # r, r': the next split slot runs
        lib.ctl_step(buf, ctypes.byref(Meas(theta, theta_dot, 0.0)))
        lib.ctl_adapt(buf)
    assert not np.array_equal(_get(lib, buf).r, after.r)
