"""Measurement of the vibration states (paper section "Measurement of States Associated
with Vibrations", Eqs. 19-20; notes sec. 8), sensor noise, and state estimation.

The control laws (Eqs. 13, 15, 16, 18) need A1, A2, B1, B2, C1 + C2 and their rates,
plus alpha', gamma'.  The paper proposes to measure the tether bowing angles at its two
ends and the subsatellite range.  With the mode shapes phi_i = sqrt2 sin(i pi xi)
(Eq. 2a), u = L sum A_i phi_i (Eq. 1a) and w = L sum B_i phi_i (Eq. 1b):

    u_,y(0) = sqrt2 pi (A1 + 2 A2),     u_,y(L) = sqrt2 pi (-A1 + 2 A2)

and the bowing angles, measured from the chord (the tether y axis), are (Eq. 19a,b)

    tan(delta1) = u_,y(0),     tan(pi - delta2) = u_,y(L),

with delta3, delta4 the in-plane analogues from w (B1, B2).  The exact inverse is

    A1 = (tan d1 + tan d2) / (2 sqrt2 pi),   A2 = (tan d1 - tan d2) / (4 sqrt2 pi),

of which Eq. 20a,b is the small-angle form (tan d ~ d; error O(d^3)).  The range is
R_s = L (1 + C1 + C2) exactly (psi_i(1) = 1, phi_i(1) = 0; Eq. 4), so
C1 + C2 = R_s / L - 1.  Only that sum is observable; it is all the control laws use.

Sensor channel layout (`N_CHANNELS` = 14; `CHANNELS` names them):

    index  name        quantity                               unit
    0-3    d1..d4      bowing angles delta1..delta4           rad
    4      R_s         subsatellite range L (1 + C1 + C2)     m
    5      alpha_m_pi  pitch offset alpha - pi                rad
    6      gamma       roll gamma                             rad
    7-10   d1_p..d4_p  d(delta_i)/dtheta                      rad/rad
    11     R_s_p       dR_s/dtheta = L (eta' (1+C1+C2) + C1' + C2')   m/rad
    12     alpha_p     alpha' = d alpha/dtheta                rad/rad
    13     gamma_p     gamma' = d gamma/dtheta                rad/rad

Rates are derivatives with respect to the true anomaly theta (the model's independent
variable), so they enter the control laws directly; multiply by thetadot [rad/s] for
per-second rates.  Every function is pure and safe under jax.jit, jax.vmap and jax.grad.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ._state import A1, A2, ALPHA, B1, B2, C1, C2, GAMMA

CHANNELS = (
    "d1",
    "d2",
    "d3",
    "d4",
    "R_s",
    "alpha_m_pi",
    "gamma",
    "d1_p",
    "d2_p",
    "d3_p",
    "d4_p",
    "R_s_p",
    "alpha_p",
    "gamma_p",
)
N_CHANNELS = len(CHANNELS)
N_VALUES = 7  # channels 0..6 are values, 7..13 their theta-rates (same order)
D1, D2, D3, D4, RANGE, PITCH, ROLL = range(N_VALUES)
D1_P, D2_P, D3_P, D4_P, RANGE_P, PITCH_P, ROLL_P = range(N_VALUES, N_CHANNELS)

_S2PI = math.sqrt(2.0) * math.pi


# ---- geometry (Eqs. 1, 2a, 19) ------------------------------------------------------


def end_slopes(x1, x2):
    """End slopes (s0, sL) = (d/dy at y = 0, at y = L) of L (x1 phi_1 + x2 phi_2).

    phi_i = sqrt2 sin(i pi y / L) (Eq. 2a), so s0 = sqrt2 pi (x1 + 2 x2) and
    sL = sqrt2 pi (-x1 + 2 x2).  (x1, x2) = (A1, A2) gives u_,y; (B1, B2) gives w_,y.

    Args:
        x1: first mode amplitude (A1 or B1), per unit L.
        x2: second mode amplitude (A2 or B2), per unit L.

    Returns:
        (s0, sL), nondimensional slopes.
    """
    return _S2PI * (x1 + 2.0 * x2), _S2PI * (-x1 + 2.0 * x2)


def bowing_angles(x1, x2):
    """The bowing angles of Eq. 19: tan d_near = s0, tan(pi - d_far) = sL.

    Principal branch, |delta| < pi/2: delta_far = arctan(-sL) = arctan(sqrt2 pi (x1 - 2 x2)).
    A symmetric bow (x1 > 0, x2 = 0) gives two positive, equal angles.

    Args:
        x1: first mode amplitude (A1 or B1), per unit L.
        x2: second mode amplitude (A2 or B2), per unit L.

    Returns:
        (delta_near, delta_far) [rad].
    """
    s0, sL = end_slopes(x1, x2)
    return jnp.arctan(s0), jnp.arctan(-sL)


def amplitudes_from_angles(d_near, d_far):
    """Exact inverse of `bowing_angles`.

    x1 = (tan d_near + tan d_far) / (2 sqrt2 pi), x2 = (tan d_near - tan d_far) / (4 sqrt2 pi);
    Eq. 20a,b is its small-angle form (`amplitudes_small_angle`).

    Args:
        d_near: delta_near [rad].
        d_far: delta_far [rad].

    Returns:
        (x1, x2), per unit L.
    """
    t0, t1 = jnp.tan(d_near), jnp.tan(d_far)
    return (t0 + t1) / (2.0 * _S2PI), (t0 - t1) / (4.0 * _S2PI)


def amplitudes_small_angle(d_near, d_far):
    """Eq. 20a,b as printed: x1 = (d1 + d2)/(2 sqrt2 pi), x2 = (d1 - d2)/(4 sqrt2 pi).

    Differs from the exact inverse by (tan d - d) terms, i.e. O(d^3) absolute (O(d^2)
    relative).

    Args:
        d_near: delta_near (d1) [rad].
        d_far: delta_far (d2) [rad].

    Returns:
        (x1, x2), per unit L.
    """
    return (d_near + d_far) / (2.0 * _S2PI), (d_near - d_far) / (4.0 * _S2PI)


# ---- sensors and estimator ----------------------------------------------------------


def sensor_values(q, qd, L, eta_p):
    """Noise-free sensor readings (N_CHANNELS,) for state (q, q') at length L (Eqs. 19, 4).

    Args:
        q: q = (alpha, gamma, A1, A2, B1, B2, C1, C2) (8,).
        qd: q' = dq/dtheta (8,).
        L: unstretched tether length [m].
        eta_p: eta' = L'/L (d/dtheta), needed for the range rate.

    Returns:
        (14,) array in the layout of the module docstring (rad, m, rad/rad, m/rad).
    """
    q, qd = jnp.asarray(q), jnp.asarray(qd)
    d1, d2 = bowing_angles(q[A1], q[A2])
    d3, d4 = bowing_angles(q[B1], q[B2])
    # rates: d/dtheta arctan(s) = s' / (1 + s^2); the slopes are linear in the amplitudes
    sa0, saL = end_slopes(q[A1], q[A2])
    sb0, sbL = end_slopes(q[B1], q[B2])
    dsa0, dsaL = end_slopes(qd[A1], qd[A2])
    dsb0, dsbL = end_slopes(qd[B1], qd[B2])
    dd1, dd2 = dsa0 / (1.0 + sa0**2), -dsaL / (1.0 + saL**2)
    dd3, dd4 = dsb0 / (1.0 + sb0**2), -dsbL / (1.0 + sbL**2)
    cs, dcs = q[C1] + q[C2], qd[C1] + qd[C2]
    R_s = L * (1.0 + cs)  # Eq. 4 at xi = 1
    dR_s = L * (eta_p * (1.0 + cs) + dcs)  # L' = eta' L
    return jnp.stack(
        [
            d1,
            d2,
            d3,
            d4,
            R_s,
            q[ALPHA] - jnp.pi,
            q[GAMMA],
            dd1,
            dd2,
            dd3,
            dd4,
            dR_s,
            qd[ALPHA],
            qd[GAMMA],
        ]
    )


def estimate(sensors, L, eta_p):
    """State estimate (q_hat, qd_hat), each (8,), from sensor readings (Eqs. 19-20, exact).

    alpha, gamma and their rates are read directly; A1, A2 (B1, B2) from delta1, delta2
    (delta3, delta4) by the exact inverse of tan (`amplitudes_from_angles`), their rates by
    the chain rule tan(d)' = d' / cos^2(d); C1 + C2 = R_s/L - 1 and
    (C1 + C2)' = R_s'/L - eta' R_s/L.  Only the sum C1 + C2 is observable: it is returned
    in the C1 slot with C2 = C2' = 0, so that q_hat[6] + q_hat[7] and qd_hat[6] + qd_hat[7]
    are the measured sum and its rate (all that Eqs. 8, 16, 18 use).  q_hat can be passed
    to `control.nondimensional_thrusts` and `control.control_forces` unchanged.

    Args:
        sensors: (14,) readings in the module's channel layout (SI; rates per rad of theta).
        L: unstretched tether length [m] (known from the reel).
        eta_p: eta' = L'/L (known from the reel).

    Returns:
        (q_hat, qd_hat), each (8,).
    """
    s = jnp.asarray(sensors)
    a1, a2 = amplitudes_from_angles(s[D1], s[D2])
    b1, b2 = amplitudes_from_angles(s[D3], s[D4])
    # d(tan d)/dtheta = d' (1 + tan^2 d)
    t1, t2, t3, t4 = (jnp.tan(s[i]) for i in (D1, D2, D3, D4))
    dt1, dt2 = s[D1_P] * (1.0 + t1**2), s[D2_P] * (1.0 + t2**2)
    dt3, dt4 = s[D3_P] * (1.0 + t3**2), s[D4_P] * (1.0 + t4**2)
    da1, da2 = (dt1 + dt2) / (2.0 * _S2PI), (dt1 - dt2) / (4.0 * _S2PI)
    db1, db2 = (dt3 + dt4) / (2.0 * _S2PI), (dt3 - dt4) / (4.0 * _S2PI)
    rho = s[RANGE] / L
    cs = rho - 1.0
    dcs = s[RANGE_P] / L - eta_p * rho
    zero = jnp.zeros_like(cs)
    q_hat = jnp.stack([s[PITCH] + jnp.pi, s[ROLL], a1, a2, b1, b2, cs, zero])
    qd_hat = jnp.stack([s[PITCH_P], s[ROLL_P], da1, da2, db1, db2, dcs, zero])
    return q_hat, qd_hat


# ---- sensor noise --------------------------------------------------------------------


class SensorNoise(eqx.Module):
    """Smooth, deterministic, seeded pseudo-random sensor noise plus bias, per channel.

    noise(theta)_c = bias_c + std_c sqrt(2/M) sum_m cos(omega_cm theta + phi_cm),

    a random-phase multisine: its variance (over theta, and over the random phases) is
    exactly std_c^2, its mean is bias_c, and it is C-infinity in theta, so adaptive ODE
    solvers see a smooth right-hand side.  The M angular frequencies of each channel are
    jittered on a grid over the band [low_fraction, 1] * bandwidth: omega_m =
    lo + (m + 1/4 + u_m/2) (hi - lo)/M with u_m ~ U[0, 1), so neighbouring frequencies are
    at least half a grid step apart; the band excludes 0 so that slow drift is carried by
    `bias` alone.  Phases are U[0, 2 pi).  Channels are independent.

    Units: std and bias in each channel's unit (rad, m, rad/rad, m/rad; see module
    docstring); bandwidth in rad of phase per rad of theta (a component of frequency
    omega has period 2 pi/omega in theta; divide a per-second band by thetadot).

    Construct with `SensorNoise(std, bias, seed, bandwidth, n_modes, low_fraction)`;
    the seed (a Python/JAX int or a jax PRNG key) is consumed at construction into the
    array leaves `omega` and `phase`, so the same seed gives the same noise and a module
    can be built under jit/vmap (e.g. a batch of seeds via `eqx.filter_vmap`).

    Args:
        std: noise standard deviation per channel (scalar or (N_CHANNELS,)).
        bias: bias per channel (scalar or (N_CHANNELS,)).
        seed: a Python/JAX int or a jax PRNG key.
        bandwidth: upper band edge [rad per rad of theta].
        n_modes: M, the number of frequencies per channel.
        low_fraction: the lower band edge as a fraction of `bandwidth`, in [0, 1).

    Attributes:
        std: (N_CHANNELS,) standard deviations.
        bias: (N_CHANNELS,) biases.
        omega: (N_CHANNELS, M) angular frequencies [rad per rad of theta].
        phase: (N_CHANNELS, M) phases [rad].
        bandwidth: upper band edge [rad per rad of theta].

    Raises:
        ValueError: n_modes < 1, or low_fraction outside [0, 1).
    """

    std: jax.Array  # (N_CHANNELS,)
    bias: jax.Array  # (N_CHANNELS,)
    omega: jax.Array  # (N_CHANNELS, M) angular frequencies [rad per rad of theta]
    phase: jax.Array  # (N_CHANNELS, M) [rad]
    bandwidth: jax.Array  # upper band edge [rad per rad of theta]

    def __init__(
        self,
        std,
        bias=0.0,
        seed=0,
        bandwidth=50.0,
        n_modes: int = 32,
        low_fraction: float = 0.1,
    ):
        n_modes = int(n_modes)
        if n_modes < 1:
            raise ValueError("n_modes must be >= 1")
        if not 0.0 <= float(low_fraction) < 1.0:
            raise ValueError("low_fraction must be in [0, 1)")
        dtype = jnp.result_type(float)
        self.std = jnp.broadcast_to(jnp.asarray(std, dtype=dtype), (N_CHANNELS,))
        self.bias = jnp.broadcast_to(jnp.asarray(bias, dtype=dtype), (N_CHANNELS,))
        self.bandwidth = jnp.asarray(bandwidth, dtype=dtype)
        key = seed if _is_key(seed) else jax.random.PRNGKey(seed)
        k_u, k_phi = jax.random.split(key)
        shape = (N_CHANNELS, n_modes)
        u = jax.random.uniform(k_u, shape, dtype=dtype)
        lo = low_fraction * self.bandwidth
        step = (self.bandwidth - lo) / n_modes
        m = jnp.broadcast_to(jnp.arange(n_modes, dtype=dtype), shape)
        self.omega = lo + (m + 0.25 + 0.5 * u) * step
        self.phase = 2.0 * jnp.pi * jax.random.uniform(k_phi, shape, dtype=dtype)

    @property
    def n_modes(self) -> int:
        """M, the number of frequencies per channel."""
        return self.omega.shape[-1]

    def __call__(self, theta):
        """Noise vector (N_CHANNELS,) at true anomaly theta [rad] (alias of `noise`)."""
        return self.noise(theta)

    def noise(self, theta):
        """The noise at a true anomaly, bias included.

        Args:
            theta: true anomaly [rad].

        Returns:
            Noise vector (N_CHANNELS,) in each channel's unit.
        """
        waves = jnp.sum(jnp.cos(self.omega * theta + self.phase), axis=-1)
        return self.bias + self.std * math.sqrt(2.0 / self.n_modes) * waves


def _is_key(seed) -> bool:
    if isinstance(seed, int):
        return False
    seed = jnp.asarray(seed) if not hasattr(seed, "dtype") else seed
    if jnp.issubdtype(seed.dtype, jax.dtypes.prng_key):
        return True
    return seed.shape == (2,) and seed.dtype == jnp.uint32  # raw PRNGKey data


def measured_state(q, qd, L, eta_p, theta, noise: SensorNoise | None = None):
    """What the controller sees: estimate(sensor_values(q, q', L, eta') + noise(theta)).

    noise = None gives the noise-free estimate, which equals (q, q') with C1 <- C1 + C2,
    C2 <- 0 (exactly, up to rounding).

    Args:
        q: coordinates (8,).
        qd: their rates q' (8,).
        L: unstretched tether length [m].
        eta_p: eta'.
        theta: true anomaly [rad] (where the noise is evaluated).
        noise: the `SensorNoise`, or None.

    Returns:
        (q_hat, qd_hat), each (8,), with C1 + C2 in the C1 slot (see `estimate`).
    """
    s = sensor_values(q, qd, L, eta_p)
    if noise is not None:
        s = s + noise.noise(theta)
    return estimate(s, L, eta_p)
