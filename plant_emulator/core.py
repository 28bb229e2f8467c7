# ruff: noqa: N803, N806 -- physics symbols (V, K_t, m_G, J_b) keep their case
"""The equations, written once for Python floats and numpy arrays alike.

Every formula takes an ``m`` operations namespace: ``FLOAT`` (math module, plain Python
control flow) for the scalar plant, whose per-period budget (≤ 50 µs) rules out numpy on
tiny arrays, or ``ARRAY`` (numpy) for the batch plant. Only arithmetic and ``m.*`` calls
appear in the formulas, so the scalar plant and the batch plant run the same physics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from plant_emulator.params import PlantParams


def _fwhere(cond: Any, a: Any, b: Any) -> Any:
    return a if cond else b


def _fclip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


def _awhere(cond: Any, a: Any, b: Any) -> Any:
    # A batch-wide constant condition (bool coefficient) needs no elementwise select.
    if cond is True or cond is False:
        return a if cond else b
    return np.where(cond, a, b)


def _aclip(v: Any, lo: Any, hi: Any) -> Any:
    return np.minimum(np.maximum(v, lo), hi)


class _Ops:
    __slots__ = (
        "abs",
        "clip",
        "exp",
        "floor",
        "maximum",
        "minimum",
        "rint",
        "sin",
        "tanh",
        "where",
    )

    def __init__(self, **fns: Callable[..., Any]) -> None:
        for name, fn in fns.items():
            setattr(self, name, fn)


FLOAT = _Ops(
    sin=math.sin,
    exp=math.exp,
    tanh=math.tanh,
    floor=math.floor,
    rint=round,  # half-to-even, like np.rint
    abs=abs,
    where=_fwhere,
    clip=_fclip,
    minimum=min,
    maximum=max,
)
ARRAY = _Ops(
    sin=np.sin,
    exp=np.exp,
    tanh=np.tanh,
    floor=np.floor,
    rint=np.rint,
    abs=np.abs,
    where=_awhere,
    clip=_aclip,
    minimum=np.minimum,
    maximum=np.maximum,
)

# Saturation bits, as in docs/trace.md.
SAT_DUTY = 1
SAT_CURRENT = 2
SAT_SPEED = 4
SAT_DRIVE = 8


class Coeffs:
    """Flat physical coefficients: floats for one scenario, (N,) arrays for a batch."""

    __slots__ = (
        "I_F",
        "Imax",
        "J1",
        "J2",
        "J_b",
        "Ke",
        "Kt",
        "MGL",
        "N",
        "R",
        "Vs",
        "asym",
        "bridge",
        "bvisc",
        "c_th",
        "d_Imax",
        "d_Ke",
        "d_Kt",
        "d_M",
        "d_N",
        "d_R",
        "d_eta",
        "d_r",
        "d_roll",
        "d_vs",
        "duty_steps",
        "eta",
        "fall",
        "has_L",
        "inv_L",
        "pwm_T",
        "pwm_switched",
        "rough_a",
        "rough_b",
        "rough_std",
        "speed_flag",
        "tauc",
        "wc",
    )

    @classmethod
    def from_params(cls, p: PlantParams) -> Coeffs:
        b, mo, d = p.body, p.motor, p.drive
        c = cls()
        c.J_b = b.J_b
        c.MGL = b.MGL
        c.c_th = b.c_theta
        c.I_F = b.I_F
        c.fall = b.fall_angle
        # Paper eq. (5) as printed: both denominators, the second with its stray 2·m_F.
        c.J1 = 2.0 * (b.m_G * b.l_G**2 + b.m_F * b.l_F**2)
        c.J2 = 2.0 * (b.m_G * b.l_G**2 + 2.0 * b.m_F * b.l_F**2)
        c.Vs = mo.V_supply
        c.Kt = mo.K_t
        c.Ke = mo.K_e
        c.R = mo.R
        c.has_L = mo.L > 0
        c.inv_L = 1.0 / mo.L if mo.L > 0 else 0.0
        c.N = mo.N
        c.eta = mo.eta_g
        c.Imax = mo.I_max
        c.bvisc = mo.b_visc
        c.tauc = mo.tau_coulomb
        c.wc = mo.coulomb_omega
        c.bridge = 1.0 if mo.bridge == "driven" else 0.0
        c.speed_flag = mo.speed_flag
        c.pwm_T = 1.0 / mo.pwm_frequency
        c.pwm_switched = mo.pwm_model == "switched"
        c.duty_steps = float(mo.duty_steps) if mo.duty_steps is not None else 0.0
        c.d_M = d.mass_total
        c.d_r = d.wheel_radius
        c.d_Kt = d.K_t
        c.d_Ke = d.K_e
        c.d_R = d.R
        c.d_N = d.N
        c.d_eta = d.eta
        c.d_Imax = d.I_max
        c.d_roll = d.c_rr * d.mass_total * b.g
        c.d_vs = d.rolling_speed
        c.asym = d.asymmetry
        # Unit-variance Ornstein–Uhlenbeck road process, exact per tick.
        c.rough_a = math.exp(-p.dt / d.roughness_tau)
        c.rough_b = math.sqrt(1.0 - c.rough_a**2)
        c.rough_std = d.roughness_std
        return c

    @classmethod
    def stack(cls, items: Sequence[Coeffs]) -> Coeffs:
        """(N,) arrays; a coefficient equal across the batch stays a Python scalar
        (array-scalar arithmetic is cheaper, and a constant bool needs no select)."""
        out = cls()
        for name in cls.__slots__:
            vals = [getattr(c, name) for c in items]
            if all(v == vals[0] for v in vals):
                setattr(out, name, vals[0])
            else:
                dtype = bool if isinstance(vals[0], bool) else np.float64
                setattr(out, name, np.asarray(vals, dtype=dtype))
        return out


# --- actuator inputs ------------------------------------------------------------------


def quantise_duty(d: Any, c: Coeffs, m: _Ops) -> Any:
    """Clip to [−1, 1], then round to the PWM resolution (1/255 on the Mega's 8-bit timer)."""
    d = m.clip(d, -1.0, 1.0)
    steps = m.where(c.duty_steps > 0, c.duty_steps, 1.0)
    return m.where(c.duty_steps > 0, m.rint(d * steps) / steps, d)


def _pwm_on_time(t: Any, duty_abs: Any, T: Any, m: _Ops) -> Any:
    """Cumulative on-time of a PWM carrier (on at the start of each period) up to t."""
    n = m.floor(t / T)
    return n * duty_abs * T + m.minimum(t - n * T, duty_abs * T)


def bridge_voltage(d: Any, a: Any, b: Any, c: Coeffs, m: _Ops) -> Any:
    """Mean H-bridge voltage over the sub-step [a, b) for duty d.

    ``average``: V_supply·d. ``switched``: the exact mean of the on/off carrier over the
    sub-step (sign-magnitude drive: ±V_supply while on, shorted while off), so the
    sub-steps see the 490 Hz ripple up to their own resolution.
    """
    avg = c.Vs * d
    da = m.abs(d)
    on = _pwm_on_time(b, da, c.pwm_T, m) - _pwm_on_time(a, da, c.pwm_T, m)
    sw = c.Vs * m.where(d < 0, -1.0, 1.0) * on / (b - a)
    return m.where(c.pwm_switched, sw, avg)


def pulse_overlap(a: Any, b: Any, t0: Any, t1: Any, m: _Ops) -> Any:
    """Length of [a, b) ∩ [t0, t1): a pulse's exact share of a sub-step."""
    return m.maximum(0.0, m.minimum(b, t1) - m.maximum(a, t0))


# --- the physics ----------------------------------------------------------------------


def qs_current(V: Any, phd: Any, ks: Any, c: Coeffs) -> Any:
    """Quasi-static (L = 0) flywheel motor current before the driver limit, A."""
    return (V - c.Ke * ks * c.N * phd) / c.R


def drive_current(Vd: Any, xd: Any, c: Coeffs) -> Any:
    """Quasi-static drive motor current before the driver limit, A."""
    return (Vd - c.d_Ke * c.d_N * xd / c.d_r) / c.d_R


def drive_accel(xd: Any, Vd: Any, fallen: Any, c: Coeffs, m: _Ops) -> Any:
    i_d = m.clip(drive_current(Vd, xd, c), -c.d_Imax, c.d_Imax)
    force = c.d_eta * c.d_N * c.d_Kt * i_d / c.d_r - c.d_roll * m.tanh(xd / c.d_vs)
    return m.where(fallen, 0.0, force / c.d_M)


def flywheel_current(phd: Any, i: Any, V: Any, ks: Any, c: Coeffs, m: _Ops) -> Any:
    """Current that makes torque: the state when L > 0, quasi-static otherwise."""
    i_qs = m.clip(qs_current(V, phd, ks, c), -c.Imax, c.Imax)
    return m.where(c.has_L, i, i_qs) * c.bridge


def rig_derivs(
    th: Any,
    thd: Any,
    phd: Any,
    i: Any,
    xd: Any,
    V: Any,
    Vd: Any,
    tau_ext: Any,
    ks: Any,
    fallen: Any,
    c: Coeffs,
    m: _Ops,
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """Time derivatives of (θ, θ̇, φ̇, i, x, ẋ) for the `rig` variant.

    J_b θ̈ = MGL sin θ − c_θ θ̇ − η_g τ_F + τ_fric + τ_ext + asym·M·ẍ
    I_F (θ̈ + φ̈) = τ_F − τ_fric,   τ_F = N K_t i,  τ_fric = b φ̇ + τ_c tanh(φ̇/ω_c)
    The bearing friction is internal: the body gets its reaction.
    """
    i_eff = flywheel_current(phd, i, V, ks, c, m)
    di = (V - c.R * i - c.Ke * ks * c.N * phd) * c.inv_L * c.bridge
    # The driver chops at I_max: the current cannot grow past its limit.
    di = m.where((m.abs(i) >= c.Imax) & (di * i > 0), 0.0, di)
    tau_F = c.N * c.Kt * ks * i_eff
    fric = c.bvisc * phd + c.tauc * m.tanh(phd / c.wc)
    xdd = drive_accel(xd, Vd, fallen, c, m)
    tau_body = (
        c.MGL * m.sin(th) - c.c_th * thd - c.eta * tau_F + fric + tau_ext + c.asym * c.d_M * xdd
    )
    thdd = m.where(fallen, 0.0, tau_body / c.J_b)
    phdd = (tau_F - fric) / c.I_F - thdd
    return thd, thdd, phdd, di, xd, xdd


def paper_derivs(
    th: Any,
    thd: Any,
    phd: Any,
    i: Any,
    xd: Any,
    V: Any,
    Vd: Any,
    tau_ext: Any,
    ks: Any,
    fallen: Any,
    c: Coeffs,
    m: _Ops,
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """The paper's eq. (5) as printed, with τ_G = −η_g τ_F; ``V`` carries τ_F (N·m).

    θ̈ = MGL sin θ / (2(m_G l_G² + m_F l_F²)) − η_g τ_F / (2(m_G l_G² + 2 m_F l_F²))
    No motor, no limits, no friction, no damping. External torques enter through the
    Lagrangian's own inertia 2(m_G l_G² + m_F l_F²). φ̇ is bookkept: I_F(θ̈ + φ̈) = τ_F.
    """
    xdd = drive_accel(xd, Vd, fallen, c, m)
    acc = (c.MGL * m.sin(th) + tau_ext + c.asym * c.d_M * xdd) / c.J1 - c.eta * ks * V / c.J2
    thdd = m.where(fallen, 0.0, acc)
    phdd = ks * V / c.I_F - thdd
    return thd, thdd, phdd, 0.0 * i, xd, xdd


Derivs = Callable[..., tuple[Any, Any, Any, Any, Any, Any]]


def rk4_substep(
    f: Derivs,
    th: Any,
    thd: Any,
    phd: Any,
    i: Any,
    x: Any,
    xd: Any,
    V: Any,
    Vd: Any,
    tau: Any,
    ks: Any,
    fallen: Any,
    h: float,
    c: Coeffs,
    m: _Ops,
) -> tuple[Any, Any, Any, Any, Any, Any, Any]:
    """One classical RK4 step with inputs held, then the driver limit and fall check."""
    h2 = 0.5 * h
    a0, a1, a2, a3, a4, a5 = f(th, thd, phd, i, xd, V, Vd, tau, ks, fallen, c, m)
    b0, b1, b2, b3, b4, b5 = f(
        th + h2 * a0, thd + h2 * a1, phd + h2 * a2, i + h2 * a3, xd + h2 * a5,
        V, Vd, tau, ks, fallen, c, m,
    )  # fmt: skip
    c0, c1, c2, c3, c4, c5 = f(
        th + h2 * b0, thd + h2 * b1, phd + h2 * b2, i + h2 * b3, xd + h2 * b5,
        V, Vd, tau, ks, fallen, c, m,
    )  # fmt: skip
    d0, d1, d2, d3, d4, d5 = f(
        th + h * c0, thd + h * c1, phd + h * c2, i + h * c3, xd + h * c5,
        V, Vd, tau, ks, fallen, c, m,
    )  # fmt: skip
    h6 = h / 6.0
    th = th + h6 * (a0 + 2.0 * (b0 + c0) + d0)
    thd = thd + h6 * (a1 + 2.0 * (b1 + c1) + d1)
    phd = phd + h6 * (a2 + 2.0 * (b2 + c2) + d2)
    i = m.clip(i + h6 * (a3 + 2.0 * (b3 + c3) + d3), -c.Imax, c.Imax)
    x = x + h6 * (a4 + 2.0 * (b4 + c4) + d4)
    xd = xd + h6 * (a5 + 2.0 * (b5 + c5) + d5)
    # Lying down is terminal: θ clamped at the fall angle, body and drive at rest.
    fallen = fallen | (m.abs(th) >= c.fall)
    th = m.where(fallen, m.clip(th, -c.fall, c.fall), th)
    thd = m.where(fallen, 0.0, thd)
    xd = m.where(fallen, 0.0, xd)
    return th, thd, phd, i, x, xd, fallen


def rig_outputs(
    phd: Any, i: Any, xd: Any, V: Any, Vd: Any, ks: Any, c: Coeffs, m: _Ops
) -> tuple[Any, Any, Any, Any]:
    """(current, τ_F, current-limit flag, drive-limit flag) at one instant."""
    i_eff = flywheel_current(phd, i, V, ks, c, m)
    tau_F = c.N * c.Kt * ks * i_eff
    i_raw = m.where(c.has_L, i, qs_current(V, phd, ks, c)) * c.bridge
    at_lim = m.abs(i_raw) >= c.Imax
    d_lim = m.abs(drive_current(Vd, xd, c)) >= c.d_Imax
    return i_eff, tau_F, at_lim, d_lim


def limit_flags(
    phd: Any, i: Any, xd: Any, V: Any, Vd: Any, ks: Any, c: Coeffs, m: _Ops
) -> tuple[Any, Any]:
    """`rig_outputs`' two flags alone (same expressions), for the sub-step loop."""
    i_raw = m.where(c.has_L, i, qs_current(V, phd, ks, c)) * c.bridge
    return m.abs(i_raw) >= c.Imax, m.abs(drive_current(Vd, xd, c)) >= c.d_Imax


def sat_bits(duty_sat: Any, cur_lim: Any, phd: Any, drive_sat: Any, c: Coeffs, m: _Ops) -> Any:
    speed = m.abs(phd) >= c.speed_flag
    return (
        m.where(duty_sat, SAT_DUTY, 0)
        + m.where(cur_lim, SAT_CURRENT, 0)
        + m.where(speed, SAT_SPEED, 0)
        + m.where(drive_sat, SAT_DRIVE, 0)
    )
