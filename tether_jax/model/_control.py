"""Thruster control laws (Eqs. 13, 15, 16, 18), saturation, and their generalized forces (Eq. 8).

Each gain K is evaluated from array leaves as

    K = [c^2(gamma) if cos2_gamma] * (const + per_nu * nu) + per_inv_eta / (-eta')

which covers every gain set of the paper (Fig. 2 uses eta' = c~, Fig. 4 the
instantaneous eta'), e.g. Fig. 2's K_alpha = c^2(gamma)(2 + nu) + 2/(-c~).
Eq. 18 (Fig. 3) is Eqs. 13/15/16 with K_A = K_B = 0, K_0 = 2,
K_alpha = K_gamma = 2 + 2/(-eta'), K_c = 5.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._feedforward import ThrustHistory
from ._params import K_CONST
from .measurements import SensorNoise

L_ON_ALWAYS = 1e12  # [m]: a switch-on length above any retrieval (the thrusters always fire)


GAIN_NAMES = ("K_gamma", "K_A1", "K_A2", "K_0", "K_alpha", "K_B1", "K_B2")


class Gain(eqx.Module):
    """One gain as an affine law in nu and 1/(-eta').

    K = [c^2(gamma) if cos2_gamma] * (const + per_nu * nu) + per_inv_eta / (-eta').

    Attributes:
        const: constant term (nondimensional).
        per_nu: coefficient of nu (nondimensional).
        per_inv_eta: coefficient of 1/(-eta') (nondimensional).
        cos2_gamma: multiply the affine part in nu by cos^2(gamma) (static).
    """

    const: float = 0.0
    per_nu: float = 0.0
    per_inv_eta: float = 0.0
    cos2_gamma: bool = eqx.field(static=True, default=False)

    def __call__(self, nu, eta_p, gamma):
        """K itself (singular at eta' = 0 when per_inv_eta != 0).

        Args:
            nu: nu = rho_t L / m_s, the tether-to-subsatellite mass ratio.
            eta_p: eta', the nondimensional length rate.
            gamma: out-of-plane angle gamma [rad].

        Returns:
            The gain K (nondimensional).
        """
        return self._base(nu, gamma) + self.per_inv_eta / (-eta_p)

    def times_eta(self, nu, eta_p, gamma):
        """K eta', the product every law uses: finite at eta' = 0 (no 0/0).

        Args:
            nu: nu = rho_t L / m_s, the tether-to-subsatellite mass ratio.
            eta_p: eta', the nondimensional length rate.
            gamma: out-of-plane angle gamma [rad].

        Returns:
            K * eta' (nondimensional).
        """
        return self._base(nu, gamma) * eta_p - self.per_inv_eta

    def _base(self, nu, gamma):
        base = self.const + self.per_nu * nu
        if self.cos2_gamma:
            base = jnp.cos(gamma) ** 2 * base
        return base


class Gains(eqx.Module):
    """Gains of Eqs. 13, 15, 16 (nondimensional) and L_T [m].

    Attributes:
        K_gamma: gain on gamma' in T_gamma (Eq. 13).
        K_A1: gain on A1' in T_gamma (Eq. 13).
        K_A2: gain on A2' in T_gamma (Eq. 13).
        K_0: constant term of T_alpha (Eq. 15).
        K_alpha: gain on alpha' in T_alpha (Eq. 15).
        K_B1: gain on B1' in T_alpha (Eq. 15).
        K_B2: gain on B2' in T_alpha (Eq. 15).
        K_c: gain on C1' + C2' in T_c (Eq. 16), nondimensional.
        L_T: length [m] below which T_c adds the tension floor (Eq. 16).
    """

    K_gamma: Gain
    K_A1: Gain
    K_A2: Gain
    K_0: Gain
    K_alpha: Gain
    K_B1: Gain
    K_B2: Gain
    K_c: float = 1.0
    L_T: float = 3000.0  # [m] length below which T_c adds the tension floor (Eq. 16)


def fig2_gains() -> Gains:
    """The gains of Fig. 2.

    K_gamma = 2 + nu + 2/(-c~), K_A1 = 10/(-c~), K_A2 = 20/(-c~), K_0 = c^2 g (2 + nu),
    K_alpha = K_0 + 2/(-c~), K_B = K_A, K_c = 1, L_T = 3 km.  With eta' = c~ throughout
    Fig. 2, 1/(-c~) is the 1/(-eta') term, so the same gains follow any c~ of the
    exponential schedule.

    Returns:
        The `Gains` of Fig. 2.
    """
    k_a1 = Gain(per_inv_eta=10.0)
    k_a2 = Gain(per_inv_eta=20.0)
    return Gains(
        K_gamma=Gain(2.0, 1.0, 2.0),
        K_A1=k_a1,
        K_A2=k_a2,
        K_0=Gain(2.0, 1.0, 0.0, cos2_gamma=True),
        K_alpha=Gain(2.0, 1.0, 2.0, cos2_gamma=True),
        K_B1=k_a1,
        K_B2=k_a2,
        K_c=1.0,
        L_T=3000.0,
    )


def fig4_gains() -> Gains:
    """The gains of Fig. 4.

    K_gamma = K_alpha = 2 + 2/(-eta'), K_A1 = K_B1 = 3/k + 10/(-eta'), K_A2 = K_B2 = 2 K_A1,
    K_0 = 2, K_c = 5, L_T = 3 km.

    Returns:
        The `Gains` of Fig. 4.
    """
    k_a1 = Gain(3.0 / K_CONST, 0.0, 10.0)
    k_a2 = Gain(6.0 / K_CONST, 0.0, 20.0)
    k_rot = Gain(2.0, 0.0, 2.0)
    return Gains(k_rot, k_a1, k_a2, Gain(2.0), k_rot, k_a1, k_a2, K_c=5.0, L_T=3000.0)


def eq18_gains() -> Gains:
    """The gains of Eq. 18 (Fig. 3): rotation-rate and range-rate feedback only.

    K_gamma = K_alpha = 2 + 2/(-eta'), K_A = K_B = 0, K_0 = 2, K_c = 5, L_T = 3 km.

    Returns:
        The `Gains` of Eq. 18.
    """
    k_rot = Gain(2.0, 0.0, 2.0)
    z = Gain()
    return Gains(k_rot, z, z, Gain(2.0), k_rot, z, z, K_c=5.0, L_T=3000.0)


class ThrustLimit(eqx.Module):
    """Saturation of each thrust at +-T_max [N].

    Calling it with (T, T_max) [N] returns the saturated thrusts [N].

    Attributes:
        sharpness: None (default) is the paper's hard clip.  A positive value s gives the
            smooth clip T_max * (u - sp(u - 1) + sp(-u - 1)), u = T / T_max,
            sp(z) = log(1 + e^{s z})/s, which is linear for |u| << 1, tends to +-T_max, has
            a non-zero gradient everywhere and recovers the hard clip as s -> infinity
            (used for gradient-based tuning).  Static.
    """

    sharpness: float | None = eqx.field(static=True, default=None)

    def __call__(self, T, T_max):
        if self.sharpness is None:
            return jnp.clip(T, -T_max, T_max)
        s = float(self.sharpness)
        u = T / T_max

        def sp(z):
            return jnp.logaddexp(0.0, s * z) / s

        return T_max * (u - sp(u - 1.0) + sp(-u - 1.0))


def nondimensional_thrusts(gains: Gains, q, qd, eta_p, nu, omega_c, L):
    """The nondimensional thrusts of Eqs. 15, 13, 16, before saturation.

    Args:
        gains: the control `Gains`.
        q: generalized coordinates (8,).
        qd: their rates q' (8,).
        eta_p: eta', the nondimensional length rate.
        nu: nu = rho_t L / m_s, the tether-to-subsatellite mass ratio.
        omega_c: omega_c = sqrt(EA / (m_s L thetadot^2)), the nondimensional longitudinal
            frequency multiplying K_c in Eq. 16.
        L: tether length [m] (for the Eq. 16 floor below L_T).

    Returns:
        (T~_alpha, T~_gamma, T~_c) stacked (3,), nondimensional.
    """
    gamma = q[1]
    Ke = {n: getattr(gains, n).times_eta(nu, eta_p, gamma) for n in GAIN_NAMES}  # K eta'
    dal, dga, da1, da2, db1, db2, dc1, dc2 = (qd[i] for i in range(8))
    T_gamma = -Ke["K_gamma"] * dga - Ke["K_A1"] * da1 + Ke["K_A2"] * da2  # Eq. 13
    T_alpha = Ke["K_0"] + Ke["K_alpha"] * dal - Ke["K_B1"] * db1 + Ke["K_B2"] * db2  # Eq. 15
    floor = 3.0 * jnp.maximum(gains.L_T - L, 0.0) / L  # Eq. 16, only for L < L_T
    T_c = -gains.K_c * omega_c * (dc1 + dc2) + floor  # Eq. 16
    return jnp.stack([T_alpha, T_gamma, T_c])


def control_forces(T_newton, q, scale):
    """The generalized forces S of the thrusts, by the exact Eq. 8.

    Args:
        T_newton: thrusts (T_alpha, T_gamma, T_c) (3,) [N].
        q: generalized coordinates (8,).
        scale: m_s L thetadot^2 [N], the unit of the nondimensional forces (Eq. 9).

    Returns:
        S (8,), nondimensional.
    """
    cs = 1.0 + q[6] + q[7]
    Ta, Tg, Tc = T_newton[0] / scale, T_newton[1] / scale, T_newton[2] / scale
    zero = jnp.zeros_like(Ta)
    # Eq. 8a-d: S_alpha = (1+C1+C2) T~_alpha c(gamma), S_gamma = -(1+C1+C2) T~_gamma,
    # S_c1 = T~_c, S_c2(mod) = 0
    return jnp.stack([cs * Ta * jnp.cos(q[1]), -cs * Tg, zero, zero, zero, zero, Tc, zero])


class Control(eqx.Module):
    """Thruster control: gains, where the thrusters fire, saturation, and what the laws see.

    Attributes:
        gains: the `Gains` of Eqs. 13, 15, 16.
        L_on: the thrusters fire for L <= L_on [m] (Fig. 2: always; Figs. 3/4: 20 km).
        limit: the `ThrustLimit` saturation.
        measured: if True, the laws are fed the state reconstructed from the sensors of
            Eqs. 19-20 (bowing angles, range, rotations and their rates;
            `measurements.py`), optionally corrupted by `noise`, instead of the true
            state.  Static.
        noise: `SensorNoise` (seeded, smooth Gaussian noise and bias per sensor) or None.
        gate_width: None (default) switches the thrusters on at L = L_on exactly (the
            paper); a positive width w [m] replaces that step by the logistic
            1 / (1 + exp((L - L_on) / w)), so that the loss is differentiable in L_on and
            across the switch (gradient-based tuning).  Static.
        feedforward: a `ThrustHistory` added to the feedback thrusts before saturation
            and the switch-on (open-loop thrust; `tether_jax.optimal`), or None (the
            paper's laws alone).

    Raises:
        ValueError: gate_width is neither None nor > 0.
    """

    gains: Gains
    L_on: float = L_ON_ALWAYS  # fire for L <= L_on [m] (Fig. 2: always; Figs. 3/4: 20 km)
    limit: ThrustLimit = ThrustLimit()
    measured: bool = eqx.field(static=True, default=False)
    noise: SensorNoise | None = None
    gate_width: float | None = eqx.field(static=True, default=None)
    feedforward: ThrustHistory | None = None

    def __check_init__(self):
        if self.gate_width is not None and not self.gate_width > 0:
            raise ValueError(f"Control.gate_width must be None or > 0 m, got {self.gate_width!r}")
