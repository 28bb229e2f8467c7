"""Double-precision reference of one RIBTC step (docs/controllers.md, "RIBTC").

Same equations as firmware/control/ribtc.c, without fixed point: backstepping errors,
output-recurrent TSK CMAC (2 inputs x 8 fields), robust term, and one forward-Euler
step of the four adaptive laws with the regularised normalised learning rates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

N_IN = 2
N_FIELDS = 8


@dataclass
class RibtcParams:
    """Network (q: 8x3, m, v, r: 2x8) and law constants, SI units."""

    q: np.ndarray
    m: np.ndarray
    v: np.ndarray
    r: np.ndarray
    y_prev: float = 0.0
    k1: float = 5.0
    delta: float = 0.5
    unit: float = 1.0  # input unit per SI unit for u_R (1: rad, 180/pi: degrees)
    mu: tuple[float, float, float, float] = (1000.0, 100.0, 100.0, 100.0)
    eps: float = 1.0
    v_floor: float = 0.02
    dt: float = 0.0015

    def __post_init__(self) -> None:
        shapes = {"q": (N_FIELDS, 3), "m": (N_IN, N_FIELDS), "v": (N_IN, N_FIELDS)}
        shapes["r"] = (N_IN, N_FIELDS)
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
            setattr(self, name, arr.copy())
        if np.any(self.v <= 0.0):
            raise ValueError("v: widths must be > 0")


@dataclass
class RibtcStep:
    tau: float
    y: float
    u_r: float
    params: RibtcParams = field(repr=False)


def simulation_set() -> RibtcParams:
    """The paper's simulation initial values (radians)."""
    m = np.tile(np.linspace(-0.21, 0.21, N_FIELDS), (N_IN, 1))
    q0 = np.array([-10, -7.5, -5, -2.5, 2.5, 5, 7.5, 10], dtype=float)
    q = np.column_stack([q0, np.full(N_FIELDS, 5.0), np.full(N_FIELDS, 5.0)])
    return RibtcParams(
        q=q, m=m, v=np.full((N_IN, N_FIELDS), 0.5), r=np.full((N_IN, N_FIELDS), 0.005)
    )


def step(p: RibtcParams, theta: float, theta_dot: float, theta_ref: float = 0.0) -> RibtcStep:
    """One control period; returns tau_F = -u and the adapted parameters (new object)."""
    e1 = theta_ref - theta
    e2 = p.k1 * e1 - theta_dot
    x = np.array([e1, e2])
    xr = x[:, None] + p.r * p.y_prev  # (2, 8)
    d = (xr - p.m) / p.v
    b = np.exp(-np.sum(d * d, axis=0))  # (8,)
    gamma = np.stack([b, b * xr[0], b * xr[1]], axis=1)  # (8, 3) = dy/dq
    psi = p.q[:, 0] + p.q[:, 1] * xr[0] + p.q[:, 2] * xr[1]
    y = float(np.sum(p.q * gamma))
    kr = p.unit * (p.delta**2 + 1.0) / (2.0 * p.delta**2)
    u_r = kr * e2
    g_m = 2.0 * b * psi * d / p.v  # dy/dm
    g_v = g_m * d  # dy/dv
    h = b * p.q[:, 1:].T - g_m  # dy/dx_r
    g_r = p.y_prev * h  # dy/dr

    def delta(mu: float, grad: np.ndarray) -> np.ndarray:
        return p.dt * mu / (p.eps + float(np.sum(grad * grad))) * e2 * grad

    new = RibtcParams(
        q=p.q + delta(p.mu[0], gamma),
        m=p.m + delta(p.mu[1], g_m),
        v=np.maximum(p.v + delta(p.mu[2], g_v), p.v_floor),
        r=p.r + delta(p.mu[3], g_r),
        y_prev=y,
        k1=p.k1,
        delta=p.delta,
        unit=p.unit,
        mu=p.mu,
        eps=p.eps,
        v_floor=p.v_floor,
        dt=p.dt,
    )
    return RibtcStep(tau=-(y + u_r), y=y, u_r=u_r, params=new)
