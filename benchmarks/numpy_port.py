"""NumPy port of `tether_jax.system.vector_field`: the scipy baseline of throughput.py.

Same pipeline as the JAX code, one stage per function, in plain Python floats (scalars)
and small NumPy arrays:

    orbit -> nondimensional groups -> eta' (schedule) -> thrusts (Eqs. 13/15/16,
    saturation, gating) -> S (Eq. 8) -> P (subsatellite drag) -> residual of A1-A8
    -> mass matrix and bias from the affine residual -> np.linalg.solve -> q''.

Scope: the default `ModelOptions()` (corrected coefficients, no tether drag), the
schedules of the paper's scenarios (`Exponential` for Fig. 2; `Mixed` = Eq. 17 above L1
with the smoothstep ramp, exponential, then uniform below L2 for Figs. 3/4; bare
`Uniform` and `LengthRateLaw` too), hard or smooth saturation, and the step or
logistic thruster gate.  Anything else (measured state, other model options) raises
`NotImplementedError` instead of silently computing something different.

eta'' (which the JAX code gets from a jvp of eta') is derived by hand: it is affine in
q'' (through alpha'' and gamma'' of Eq. 17), so `eta_prime` returns eta' together with
the coefficients (e0, g_alpha, g_gamma) of eta'' = e0 + g_alpha alpha'' + g_gamma gamma''.

The mass matrix is assembled by evaluating the residual, which is affine in q'', at
q'' = 0 (the bias r0) and at the unit vectors scaled by a power of two s (columns
M e_j = (r(s e_j) - r0) / s); the scale keeps the large q''-free terms of r0 (up to
~1e5 at 250 m) from cancelling digits of the O(1) mass-matrix entries.  The nine
probes are evaluated at once, as NumPy arrays of shape (9,).

Usage:
    port = NumpyVectorField.from_tether(params, scenario)
    dy = port(theta, y)          # y (21,) as in tether_jax.system
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from tether_jax import ModelOptions
from tether_jax.model import DENSITY_TABLE, K_CONST
from tether_jax.model import GAIN_NAMES as _GAIN_NAMES
from tether_jax.model.schedules import Exponential, LengthRateLaw, Mixed, Uniform

PI2 = math.pi**2
N_STATE = 21

# Default ModelOptions() constants (docs/model.md, "Errata"); see `_check_options`.
X1_C2_STIFFNESS = 40.0 / (3.0 * PI2)  # energy-consistent C2 A2 coefficient in A3/A5
X2_C2_STIFFNESS = 10.0 / (3.0 * PI2)  # ... and C2 A1 in A4/A6
N46 = 3.0  # eta' coefficient of the (1 + alpha')(...) B2 / A2 term of A4/A6
CUBIC_B1B2SQ = 6.0  # the 6 B1 B2^2 cubic of A5
A8_LENGTH_CONSTANT = 0.25  # multiplies (eta'' + eta'^2 - F eta') in A8
GRAVITY_ELASTIC = 0.0  # delta_G of A2 (no gravity x elastic products)

PROBE_SCALE = 2.0**20  # power of two: the division by it is exact


def _f(x) -> float:
    return float(np.asarray(x))


# --------------------------------------------------------------------------------------
# Inputs: plain floats extracted from tether_jax's Params / Scenario
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhysParams:
    """The physical parameters the vector field needs (SI), with derived EA, rho_t, a."""

    m_s: float
    drag_coefficient: float
    projected_area: float
    EA: float
    rho_t: float
    orbit_rate: float
    eccentricity: float
    inclination: float
    L_initial: float
    thrust_limit: float
    semi_major_axis: float
    earth_radius: float
    earth_rotation_rate: float

    @classmethod
    def from_tether(cls, p) -> PhysParams:
        area = math.pi * _f(p.tether_diameter) ** 2 / 4.0
        mu, n = _f(p.mu), _f(p.orbit_rate)
        return cls(
            m_s=_f(p.m_s),
            drag_coefficient=_f(p.drag_coefficient),
            projected_area=_f(p.projected_area),
            EA=_f(p.youngs_modulus) * area,
            rho_t=_f(p.tether_density) * area,
            orbit_rate=n,
            eccentricity=_f(p.eccentricity),
            inclination=_f(p.inclination),
            L_initial=_f(p.L_initial),
            thrust_limit=_f(p.thrust_limit),
            semi_major_axis=(mu / n**2) ** (1.0 / 3.0),
            earth_radius=_f(p.earth_radius),
            earth_rotation_rate=_f(p.earth_rotation_rate),
        )


@dataclass(frozen=True)
class GainLaw:
    """K eta' = [c^2(gamma)] (const + per_nu nu) eta' - per_inv_eta (tether_jax Gain)."""

    const: float
    per_nu: float
    per_inv_eta: float
    cos2_gamma: bool

    def times_eta(self, nu, eta_p, cg2):
        base = self.const + self.per_nu * nu
        if self.cos2_gamma:
            base = cg2 * base
        return base * eta_p - self.per_inv_eta


@dataclass(frozen=True)
class ControlLaw:
    """Gains of Eqs. 13/15/16, the firing length, saturation and gate."""

    gains: dict
    K_c: float
    L_T: float
    L_on: float
    sharpness: float | None
    gate_width: float | None

    @classmethod
    def from_tether(cls, control) -> ControlLaw:
        if getattr(control, "measured", False):
            raise NotImplementedError("numpy_port: measured-state control is not ported")
        g = control.gains
        gains = {
            n: GainLaw(_f(k.const), _f(k.per_nu), _f(k.per_inv_eta), bool(k.cos2_gamma))
            for n in _GAIN_NAMES
            for k in [getattr(g, n)]
        }
        sharp = control.limit.sharpness
        width = getattr(control, "gate_width", None)
        return cls(
            gains,
            _f(g.K_c),
            _f(g.L_T),
            _f(control.L_on),
            None if sharp is None else float(sharp),
            None if width is None else float(width),
        )


@dataclass(frozen=True)
class Schedule:
    """Length law.  kind: "exponential", "uniform", "eq17" or "mixed"."""

    kind: str
    c: float  # c~
    L_ref: float = 0.0  # uniform: eta' = c~ L_ref / L
    K_alpha: float = 0.0  # Eq. 17 gains
    K_gamma: float = 0.0
    K_c_coeff: float = 0.0
    K_B1: float = 0.0
    B1_initial: float = 0.0
    L1: float = 0.0  # mixed: Eq. 17 above L1 (ramped over L1 .. L1 + ramp) ...
    L2: float = 0.0  # ... exponential down to L2, uniform below
    ramp: float = 1.0

    @classmethod
    def from_tether(cls, s) -> Schedule:
        if isinstance(s, Exponential):
            return cls("exponential", _f(s.c_tilde))
        if isinstance(s, Uniform):
            return cls("uniform", _f(s.c_tilde), L_ref=_f(s.L_ref))
        if isinstance(s, LengthRateLaw):
            return cls("eq17", _f(s.c_tilde), **cls._law(s))
        if isinstance(s, Mixed):
            return cls(
                "mixed",
                _f(s.law.c_tilde),
                L1=_f(s.L1),
                L2=_f(s.L2),
                ramp=_f(s.ramp_length),
                **cls._law(s.law),
            )
        raise NotImplementedError(f"numpy_port: schedule {type(s).__name__} is not ported")

    @staticmethod
    def _law(law) -> dict:
        return dict(
            K_alpha=_f(law.K_alpha),
            K_gamma=_f(law.K_gamma),
            K_c_coeff=_f(law.K_c_coeff),
            K_B1=_f(law.K_B1),
            B1_initial=_f(law.B1_initial),
        )


def _check_options(options) -> None:
    """Only the default model is ported (slack_criterion only moves the event)."""
    default = ModelOptions(slack_criterion=options.slack_criterion)
    # the static fields (quasi_static_ratio is an array leaf and only acts with
    # longitudinal="quasi_static", which is compared here)
    static = [f for f in default.__dataclass_fields__ if f != "quasi_static_ratio"]
    if any(getattr(options, f) != getattr(default, f) for f in static):
        raise NotImplementedError(
            f"numpy_port: only the default ModelOptions are ported, got {options}"
        )


# --------------------------------------------------------------------------------------
# Stages
# --------------------------------------------------------------------------------------


def orbit_at(p: PhysParams, theta):
    """(thetadot, F, G, radius) of the Keplerian shuttle orbit at true anomaly theta."""
    e = p.eccentricity
    one_ec = 1.0 + e * math.cos(theta)
    thetadot = p.orbit_rate * one_ec**2 / (1.0 - e**2) ** 1.5
    radius = p.semi_major_axis * (1.0 - e**2) / one_ec
    return thetadot, 2.0 * e * math.sin(theta) / one_ec, 1.0 / one_ec, radius


def nd_groups(p: PhysParams, L, thetadot):
    """(nu, omega_c^2, Omega^2) at unstretched length L."""
    nu = p.rho_t * L / p.m_s
    omega_c2 = p.EA / (p.m_s * L * thetadot**2)
    return nu, omega_c2, omega_c2 / nu


def _eq17(s: Schedule, p: PhysParams, L, thetadot, F, q, qd):
    """Modulation m of Eq. 17 (eta' = c~ (1 + m)), and rate(eta') -> (m0, m_a, m_g) with
    dm/dtheta = m0 + m_a alpha'' + m_g gamma''.

    Along the trajectory L' = L eta' and thetadot' = -F thetadot, so
    d ln omega_c^2 / dtheta = 2F - eta'."""
    omega_c2 = p.EA / (p.m_s * L * thetadot**2)
    C1s = 3.0 / omega_c2  # subsatellite-end static strain
    Kc = s.K_c_coeff * math.sqrt(omega_c2) / (-s.c)
    m = -(
        s.K_alpha * qd[0]
        + s.K_gamma * qd[1] ** 2
        + Kc * (q[6] - C1s)
        + s.K_B1 * (q[4] ** 2 - s.B1_initial**2)
    )

    def rate(eta_p):
        dlog = 2.0 * F - eta_p
        dKc, dC1s = 0.5 * Kc * dlog, -C1s * dlog
        m0 = -(dKc * (q[6] - C1s) + Kc * (qd[6] - dC1s) + 2.0 * s.K_B1 * q[4] * qd[4])
        return m0, -s.K_alpha, -2.0 * s.K_gamma * qd[1]

    return m, rate


def eta_prime(s: Schedule, p: PhysParams, L, thetadot, F, q, qd):
    """eta' and the coefficients (e0, g_alpha, g_gamma) of the affine eta''(q'')."""
    c = s.c
    if s.kind == "exponential":
        return c, (0.0, 0.0, 0.0)
    if s.kind == "uniform":
        ep = c * s.L_ref / L
        return ep, (-ep * ep, 0.0, 0.0)  # d/dtheta (c L_ref / L) = -eta'^2
    if s.kind == "eq17":
        m, rate = _eq17(s, p, L, thetadot, F, q, qd)
        ep = c * (1.0 + m)
        m0, ma, mg = rate(ep)
        return ep, (c * m0, c * ma, c * mg)
    # mixed: Eq. 17 ramped in over L1 < L < L1 + ramp, exponential, then uniform below L2
    if L > s.L1:
        x_raw = (L - s.L1) / s.ramp
        x = min(max(x_raw, 0.0), 1.0)
        w = x * x * (3.0 - 2.0 * x)  # smoothstep: 0 at L1, 1 at L1 + ramp
        m, rate = _eq17(s, p, L, thetadot, F, q, qd)
        ep = c * (1.0 + w * m)
        m0, ma, mg = rate(ep)
        dw = 6.0 * x * (1.0 - x) * (L * ep / s.ramp) if x_raw < 1.0 else 0.0
        return ep, (c * (dw * m + w * m0), c * w * ma, c * w * mg)
    if L > s.L2:
        return c, (0.0, 0.0, 0.0)
    ep = c * s.L2 / L
    return ep, (-ep * ep, 0.0, 0.0)


def thrusts(ctl: ControlLaw, p: PhysParams, q, qd, eta_p, nu, omega_c2, L, thetadot):
    """Applied (T_alpha, T_gamma, T_c) [N]: Eqs. 15, 13, 16, saturation, gate."""
    cg2 = math.cos(q[1]) ** 2
    Ke = {n: law.times_eta(nu, eta_p, cg2) for n, law in ctl.gains.items()}  # K eta'
    dal, dga, da1, da2, db1, db2, dc1, dc2 = qd
    T_gamma = -Ke["K_gamma"] * dga - Ke["K_A1"] * da1 + Ke["K_A2"] * da2  # Eq. 13
    T_alpha = Ke["K_0"] + Ke["K_alpha"] * dal - Ke["K_B1"] * db1 + Ke["K_B2"] * db2  # Eq. 15
    floor = 3.0 * max(ctl.L_T - L, 0.0) / L  # Eq. 16, only below L_T
    T_c = -ctl.K_c * math.sqrt(omega_c2) * (dc1 + dc2) + floor  # Eq. 16
    scale = p.m_s * L * thetadot**2  # Eq. 9
    T = [saturate(ctl, t * scale, p.thrust_limit) for t in (T_alpha, T_gamma, T_c)]
    if ctl.gate_width is None:
        return T if L <= ctl.L_on else [0.0, 0.0, 0.0]
    gate = 1.0 / (1.0 + math.exp(-(ctl.L_on - L) / ctl.gate_width))
    return [t * gate for t in T]


def saturate(ctl: ControlLaw, T, T_max):
    """Hard clip at +-T_max, or tether_jax's smooth clip of given sharpness."""
    if ctl.sharpness is None:
        return min(max(T, -T_max), T_max)
    s, u = ctl.sharpness, T / T_max
    sp = lambda z: np.logaddexp(0.0, s * z) / s  # noqa: E731
    return T_max * (u - sp(u - 1.0) + sp(-u - 1.0))


def control_forces(T, q, scale):
    """S (8,) of Eq. 8 from the thrusts [N]."""
    cs = 1.0 + q[6] + q[7]
    Ta, Tg, Tc = T[0] / scale, T[1] / scale, T[2] / scale
    return np.array([cs * Ta * math.cos(q[1]), -cs * Tg, 0.0, 0.0, 0.0, 0.0, Tc, 0.0])


def atmospheric_density(altitude_m):
    """Vallado's piecewise-exponential atmosphere [kg/m^3]."""
    h_km = altitude_m / 1e3
    i = max(bisect.bisect_right(_H0_KM_LIST, h_km) - 1, 0)
    return _RHO0_LIST[i] * math.exp(-(h_km - _H0_KM_LIST[i]) / _SCALE_KM_LIST[i])


_H0_KM, _RHO0, _SCALE_KM = DENSITY_TABLE
_H0_KM_LIST = [float(x) for x in _H0_KM]
_RHO0_LIST = [float(x) for x in _RHO0]
_SCALE_KM_LIST = [float(x) for x in _SCALE_KM]


def aerodynamic_forces(p: PhysParams, theta, orbit, q, qd, eta_p, L):
    """P (8,): free-molecular drag on the subsatellite, relative to the rotating air."""
    thetadot, F, _, r0 = orbit
    sa, ca, sg, cg = math.sin(q[0]), math.cos(q[0]), math.sin(q[1]), math.cos(q[1])
    i = np.array([cg, sg * ca, sg * sa])  # tether frame in orbital-frame components
    j = np.array([-sg, cg * ca, cg * sa])
    k = np.array([0.0, -sa, ca])
    cs = 1.0 + q[6] + q[7]
    ell = L * cs  # subsatellite range
    ell_dot = L * thetadot * (eta_p * cs + qd[6] + qd[7])
    dj_dt = thetadot * (qd[0] * cg * k - qd[1] * i)
    x0_cross_j = np.array([0.0, -j[2], j[1]])
    v_s = ell_dot * j + ell * dj_dt + thetadot * ell * x0_cross_j
    v0 = np.array([0.0, 0.5 * r0 * F * thetadot, r0 * thetadot])
    inc = p.inclination
    z_axis = np.array(
        [math.cos(inc), math.sin(inc) * math.sin(theta), math.sin(inc) * math.cos(theta)]
    )
    r = np.array([0.0, r0, 0.0]) + ell * j
    v_r = v0 + v_s - p.earth_rotation_rate * np.cross(z_axis, r)
    altitude = math.sqrt(float(r @ r)) - p.earth_radius
    speed = math.sqrt(float(v_r @ v_r) + 1e-30)
    rho = atmospheric_density(altitude)
    force = -0.5 * rho * p.drag_coefficient * p.projected_area * speed * v_r
    scale = p.m_s * L * thetadot**2
    Fi, Fj, Fk = (float(force @ e) / scale for e in (i, j, k))
    return np.array([cs * cg * Fk, -cs * Fi, 0.0, 0.0, 0.0, 0.0, Fj, 0.0])


def residual(qdd, eta_pp, q, qd, eta_p, groups, forces):
    """LHS - RHS of A1-A8 (default ModelOptions), a transcription of dynamics.residual.

    q, qd: sequences of 8 floats; qdd: 8 entries and eta_pp, each a float or an array
    (several q'' probes at once).  groups = (nu, omega_c^2, Omega^2, F, G).  Returns an
    array of shape (8,) or (8,) + probe shape."""
    k = K_CONST
    nu, wc2, W2, F, G = groups
    al, ga, a1, a2, b1, b2, c1, c2 = q
    dal, dga, da1, da2, db1, db2, dc1, dc2 = qd
    ddal, ddga, dda1, dda2, ddb1, ddb2, ddc1, ddc2 = qdd
    ep, epp = eta_p, eta_pp

    sa, ca = math.sin(al), math.cos(al)
    sg, cg = math.sin(ga), math.cos(ga)
    tg = sg / cg
    s2g, c2g = 2.0 * sg * cg, cg * cg - sg * sg
    cg2, ca2 = cg * cg, ca * ca

    # the A1-A8 transcription keeps the layout of the paper's rows (as tether_jax/dynamics.py)
    # fmt: off
    ap = 1.0 + dal
    Lam = epp - F * ep + 3.0 * ep**2
    EL = epp + ep**2 - F * ep
    nu3, nu5 = 1.0 + nu / 3.0, 1.0 + nu / 5.0
    damp_rigid = 2.0 * ep * (1.0 + nu / 2.0) / nu3
    Aa, dAa, ddAa = a1 - 0.5 * a2, da1 - 0.5 * da2, dda1 - 0.5 * dda2
    Bb, dBb, ddBb = b1 - 0.5 * b2, db1 - 0.5 * db2, ddb1 - 0.5 * ddb2
    Cs, dCs = c1 + c2, dc1 + dc2
    Cn, dCn = c1 / 3.0 + c2 / 5.0, dc1 / 3.0 + dc2 / 5.0
    stiff_rigid_g = ap**2 + 3.0 * G * ca2
    dG = GRAVITY_ELASTIC
    stiff_g_elastic = ap**2 + dG * 3.0 * G * ca2
    e83 = ep  # (8/3) eta' coupling (corrected)
    x1, x2 = X1_C2_STIFFNESS, X2_C2_STIFFNESS
    n46, cub5 = N46, CUBIC_B1B2SQ

    # (A1) pitch alpha
    r_al = (
        (ddal + ap * (-F - 2.0 * dga * tg + damp_rigid) + 3.0 * G * sa * ca) * cg2 * nu3
        + k * nu * ((ddal * s2g + ap * (-F * s2g + 3.0 * ep * s2g + 2.0 * dga * c2g)) * Aa
                    + ap * s2g * dAa)
        - 4.0 * k * nu * cg * ((epp - F * ep + 3.0 * ep**2 - ep * dga * tg) * b1 + ep * db1)
        + k * nu * cg * (ddBb + (6.0 * ep - F) * dBb
                         + (3.0 * Lam + dga**2 + (ddga - F * dga) * tg) * Bb)
        + 2.0 * ap * cg2 * (dCs + ep * Cs)
        + 2.0 * nu * cg2 * (ap * dCn + (ddal + ap * (-F - 2.0 * dga * tg + 3.0 * ep)) * Cn)
    )

    # (A2) roll gamma
    r_ga = (
        (ddga + dga * (-F + damp_rigid) + stiff_rigid_g * sg * cg) * nu3
        + 4.0 * k * nu * (Lam * a1 + ep * da1)
        - k * nu * (ddAa + (6.0 * ep - F) * dAa + (3.0 * Lam + stiff_g_elastic * c2g) * Aa)
        - 4.0 * k * nu * ap * ep * sg * b1
        + k * nu * sg * (2.0 * ap * dBb
                         + (ddal + ap * (6.0 * ep - F) - dG * 3.0 * G * sa * ca) * Bb)
        + 2.0 * dga * (dCs + ep * Cs)
        + 2.0 * nu * (dga * dCn + (ddga + dga * (-F + 3.0 * ep) + stiff_g_elastic * sg * cg) * Cn)
    )

    roll_drive = stiff_rigid_g * sg * cg
    pitch_drive = 3.0 * G * sa * ca
    lin1 = 1.5 * (epp - F * ep) + (2.0 - PI2 / 3.0) * ep**2
    lin12 = 4.0 / 3.0 * (epp - F * ep) + 76.0 / 9.0 * ep**2
    lin21 = 4.0 / 3.0 * (epp - F * ep) - 4.0 / 9.0 * ep**2
    lin2 = 1.5 * (epp - F * ep) + (2.0 - 4.0 * PI2 / 3.0) * ep**2
    cor1 = dc1 + (1.0 - 6.0 / PI2) * (dc2 - 2.0 * ep * c2)
    cor2 = dc1 + (1.0 - 1.5 / PI2) * (dc2 - 2.0 * ep * c2)
    k1 = c1 + (1.0 + 1.5 / PI2) * c2
    k2 = c1 + (1.0 + 3.0 / (8.0 * PI2)) * c2
    euler_g = ddal * sg + ap * (dga * cg - F * sg + 3.0 * ep * sg)
    euler_g46 = ddal * sg + ap * (dga * cg - F * sg + n46 * ep * sg)
    e83sg = 8.0 / 3.0 * ap * ep * sg

    # (A3) A1
    r_a1 = (
        dda1 + (3.0 * ep - F) * da1 - 8.0 / 3.0 * e83 * da2 + lin1 * a1 - lin12 * a2
        - k * (ddga + dga * (-F + 4.0 * ep) + roll_drive)
        - 2.0 * k * dga * cor1
        + PI2 * W2 * (k1 * a1 - x1 * c2 * a2
                      + PI2 * (0.75 * a1**3 + 0.75 * a1 * b1**2 + 6.0 * a1 * a2**2
                               + 4.0 * a2 * b1 * b2 + 2.0 * a1 * b2**2))
        - (2.0 * ap * sg * db1 + euler_g * b1) + e83sg * b2
    )

    # (A4) A2
    r_a2 = (
        dda2 + (3.0 * ep - F) * da2 + 8.0 / 3.0 * e83 * da1 + lin21 * a1 + lin2 * a2
        + 0.5 * k * (ddga - F * dga + roll_drive)
        + k * dga * cor2
        + 4.0 * PI2 * W2 * (k2 * a2 - x2 * c2 * a1
                            + 0.5 * PI2 * (3.0 * a1**2 * a2 + 6.0 * a2**3 + 2.0 * a1 * b1 * b2
                                           + a2 * b1**2 + 6.0 * a2 * b2**2))
        - (2.0 * ap * sg * db2 + euler_g46 * b2) - e83sg * b1
    )

    # (A5) B1
    r_b1 = (
        ddb1 + (3.0 * ep - F) * db1 - 8.0 / 3.0 * e83 * db2 + lin1 * b1 - lin12 * b2
        + k * cg * (ddal + ap * (-F + 4.0 * ep - 2.0 * dga * tg) + pitch_drive)
        + 2.0 * k * ap * cg * cor1
        + PI2 * W2 * (k1 * b1 - x1 * c2 * b2
                      + PI2 * (0.75 * b1**3 + 0.75 * b1 * a1**2 + 4.0 * b2 * a1 * a2
                               + 2.0 * b1 * a2**2 + cub5 * b1 * b2**2))
        + (2.0 * ap * sg * da1 + euler_g * a1) - e83sg * a2
    )

    # (A6) B2
    r_b2 = (
        ddb2 + (3.0 * ep - F) * db2 + 8.0 / 3.0 * e83 * db1 + lin21 * b1 + lin2 * b2
        - 0.5 * k * cg * (ddal + ap * (-F - 2.0 * dga * tg) + pitch_drive)
        - k * ap * cg * cor2
        + 4.0 * PI2 * W2 * (k2 * b2 - x2 * c2 * b1
                            + 0.5 * PI2 * (3.0 * b1**2 * b2 + 6.0 * b2**3 + 2.0 * b1 * a1 * a2
                                           + a1**2 * b2 + 6.0 * a2**2 * b2))
        + (2.0 * ap * sg * da2 + euler_g46 * a2) + e83sg * a1
    )

    centrifugal = ap**2 * cg2 + dga**2 + (3.0 * ca2 * cg2 - 1.0) * G
    transverse_sq = a1**2 + 4.0 * a2**2 + b1**2 + 4.0 * b2**2

    # (A7) C1
    r_c1 = (
        nu3 * (ddc1 - F * dc1) + nu5 * (ddc2 - F * dc2)
        + (2.0 + nu) * ep * dc1 + (2.0 + 0.7 * nu) * ep * dc2
        + (1.0 + 0.5 * nu + Cs) * EL
        - nu3 * centrifugal
        + wc2 * (Cs + 0.5 * PI2 * transverse_sq)
        + 2.0 * k * nu * (dga * dAa + (ddga + dga * (-F + 3.0 * ep)) * Aa)
        - 2.0 * k * nu * cg * (ap * dBb + (ddal + ap * (-F + 3.0 * ep - dga * tg)) * Bb)
    )

    # (A8) modified C2 = (C1-eq - C2-eq) / nu
    A8, dA8 = a1 - 0.125 * a2, da1 - 0.125 * da2
    B8, dB8 = b1 - 0.125 * b2, db1 - 0.125 * db2
    r_c2 = (
        2.0 / 15.0 * (ddc1 - F * dc1) + 2.0 / 35.0 * (ddc2 - F * dc2)
        + 0.5 * ep * dc1 + 19.0 / 70.0 * ep * dc2
        + A8_LENGTH_CONSTANT * EL
        - 2.0 / 15.0 * centrifugal
        + W2 * (-0.8 * c2 - 0.75 * (a1**2 + a2**2 + b1**2 + b2**2)
                + 40.0 / 3.0 * (a1 * a2 + b1 * b2))
        + 12.0 / PI2 * k * (dga * dA8 + (ddga + dga * (-F + 3.0 * ep)) * A8)
        - 12.0 / PI2 * k * cg * (ap * dB8 + (ddal + ap * (-F - dga * tg + 3.0 * ep)) * B8)
        + 4.0 * k * ep * (1.0 - 6.0 / PI2) * (ap * cg * b1 - dga * a1)
        - 2.0 * k * ep * (1.0 - 1.5 / PI2) * (ap * cg * b2 - dga * a2)
    )

    # fmt: on
    rows = np.broadcast_arrays(r_al, r_ga, r_a1, r_a2, r_b1, r_b2, r_c1, r_c2)
    lhs = np.stack(rows)
    return lhs - np.reshape(forces, (8,) + (1,) * (lhs.ndim - 1))


def mass_and_bias(affine_residual):
    """(M, r0) of the affine map r(x) = M x + r0 on R^8, from one vectorised evaluation
    at x = 0 and x = s e_j (j = 1..8)."""
    probes = np.zeros((8, 9))
    probes[:, 1:] = PROBE_SCALE * np.eye(8)
    R = affine_residual(probes)  # (8, 9)
    r0 = R[:, 0]
    return (R[:, 1:] - r0[:, None]) / PROBE_SCALE, r0


# --------------------------------------------------------------------------------------
# The vector field
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NumpyVectorField:
    """dy/dtheta (21,) of tether_jax.system.vector_field, for scipy's solve_ivp."""

    params: PhysParams
    control: ControlLaw
    schedule: Schedule

    @classmethod
    def from_tether(cls, params, scenario) -> NumpyVectorField:
        """From a tether_jax `Params` and `Scenario` (unbatched)."""
        _check_options(scenario.options)
        return cls(
            PhysParams.from_tether(params),
            ControlLaw.from_tether(scenario.control),
            Schedule.from_tether(scenario.schedule),
        )

    def __call__(self, theta, y):
        p = self.params
        theta = float(theta)
        q, qd, eta = y[:8].tolist(), y[8:16].tolist(), float(y[16])
        orbit = orbit_at(p, theta)
        thetadot, F, G, _ = orbit
        L = p.L_initial * math.exp(eta)
        nu, omega_c2, Omega2 = nd_groups(p, L, thetadot)
        eta_p, (e0, g_al, g_ga) = eta_prime(self.schedule, p, L, thetadot, F, q, qd)

        T = thrusts(self.control, p, q, qd, eta_p, nu, omega_c2, L, thetadot)
        forces = control_forces(T, q, p.m_s * L * thetadot**2)  # S, Eq. 8
        forces = forces + aerodynamic_forces(p, theta, orbit, q, qd, eta_p, L)  # P

        groups = (nu, omega_c2, Omega2, F, G)

        def r(qdd):
            eta_pp = e0 + g_al * qdd[0] + g_ga * qdd[1]
            return residual(qdd, eta_pp, q, qd, eta_p, groups, forces)

        M, r0 = mass_and_bias(r)
        qdd = np.linalg.solve(M, -r0)
        dt_dtheta = 1.0 / thetadot
        out = np.empty(N_STATE)
        out[:8] = qd
        out[8:16] = qdd
        out[16] = eta_p
        out[17] = dt_dtheta
        out[18:21] = np.abs(T) * dt_dtheta
        return out


def end_tensions(params: PhysParams, y):
    """(tension at the shuttle, at the subsatellite) [N], as tether_jax.system.outputs."""
    a1, a2, b1, b2, c1, c2 = (float(v) for v in y[2:8])
    eps0 = c1 + PI2 * ((a1 + 2.0 * a2) ** 2 + (b1 + 2.0 * b2) ** 2)
    eps1 = c1 + 3.0 * c2 + PI2 * ((a1 - 2.0 * a2) ** 2 + (b1 - 2.0 * b2) ** 2)
    return params.EA * eps0, params.EA * eps1
