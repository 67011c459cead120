"""Retrieval (length) schedules: eta' = d ln(L/L_i) / d theta as a pure function of the state.

A schedule is a subclass of `AbstractSchedule` with

    eta_prime(params, theta, q, qd, eta) -> eta'
    nominal_theta(params) -> an estimate of the retrieval angle [rad] (sets t1)
    tunable_fields: the field paths (relative to the schedule) gradient tuning may move

eta'' is never written by hand: the vector field differentiates `eta_prime` along
the trajectory with `jax.jvp` (tangent (1, q', q'', eta')), so a state-dependent law
(Eq. 17) contributes its q'' terms to the mass matrix exactly -- no lag, no finite
differences.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._params import Params, orbit_at
from ._validate import is_concrete


class AbstractSchedule(eqx.Module):
    """A length law.

    Subclasses are final `eqx.Module`s whose array fields are the law's parameters (SI,
    or per radian of orbit).

    Attributes:
        tunable_fields: paths of the fields (relative to the schedule, e.g. "c_tilde" or
            "law.K_B1") that gradient tuning may move (`tether_jax.tuning.tunables(...,
            schedule=True)`); a user's own schedule declares its own.
    """

    tunable_fields: ClassVar[tuple[str, ...]]

    @abc.abstractmethod
    def eta_prime(self, p: Params, theta, q, qd, eta):
        """eta' = d ln(L / L_i) / d theta at this state.

        Args:
            p: the `Params`.
            theta: true anomaly [rad].
            q: coordinates (8,).
            qd: their rates q' (8,).
            eta: ln(L / L_i).

        Returns:
            eta' [1/rad] (< 0 while reeling in).
        """

    @abc.abstractmethod
    def nominal_theta(self, p: Params):
        """An estimate of the retrieval angle of the undisturbed retrieval.

        The solve integrates to `SolverConfig.t1_factor` times it.

        Args:
            p: the `Params`.

        Returns:
            The angle [rad].
        """


def _check_negative(name, v):
    if is_concrete(v) and not np.all(np.asarray(v, float) < 0):
        raise ValueError(f"{name} must be < 0 (retrieval), got {v!r}")


class Exponential(AbstractSchedule):
    """Exponential retrieval L' = c~ L, i.e. eta' = c~ (Fig. 2).

    Attributes:
        c_tilde: c~ [1/rad], < 0.
        tunable_fields: ("c_tilde",).

    Raises:
        ValueError: a concrete c_tilde that is not < 0.
    """

    c_tilde: float = -0.36
    tunable_fields: ClassVar[tuple[str, ...]] = ("c_tilde",)

    def __check_init__(self):
        _check_negative("Exponential.c_tilde", self.c_tilde)

    def eta_prime(self, p: Params, theta, q, qd, eta):
        return jnp.asarray(self.c_tilde) + 0.0 * eta

    def nominal_theta(self, p: Params):
        return p.eta_final / jnp.asarray(self.c_tilde)


class Uniform(AbstractSchedule):
    """Constant reel-in speed L' = L'_ref (e = 0), i.e. eta'' + eta'^2 = 0.

    eta' = c~ L_ref / L: equals c~ at L = L_ref and grows in magnitude as L shrinks.

    Attributes:
        c_tilde: c~ [1/rad], < 0.
        L_ref: the length [m] at which eta' = c~.
        tunable_fields: ("c_tilde",).

    Raises:
        ValueError: a concrete c_tilde that is not < 0.
    """

    c_tilde: float = -0.36
    L_ref: float = 10e3  # [m]
    tunable_fields: ClassVar[tuple[str, ...]] = ("c_tilde",)

    def __check_init__(self):
        _check_negative("Uniform.c_tilde", self.c_tilde)

    def eta_prime(self, p: Params, theta, q, qd, eta):
        L = p.L_initial * jnp.exp(eta)
        return jnp.asarray(self.c_tilde) * self.L_ref / L

    def nominal_theta(self, p: Params):
        return (p.L_initial - p.L_final) / (-jnp.asarray(self.c_tilde) * self.L_ref)


class LengthRateLaw(AbstractSchedule):
    """The length-rate law of Eq. 17.

    eta' = c~ {1 - Kb_alpha alpha' - Kb_gamma gamma'^2 - Kb_c (C1 - C1s)
    - Kb_B1 [B1^2 - B1(0)^2]}, with Kb_c = K_c_coeff * omega_c / (-c~) and
    C1s = 3 m_s L thetadot^2 / EA = 3 / omega_c^2 (the subsatellite-end static strain).
    The defaults are the paper's gains.

    Attributes:
        c_tilde: c~ [1/rad], < 0.
        K_alpha: Kb_alpha (paper: 1).
        K_gamma: Kb_gamma (paper: 9).
        K_c_coeff: Kb_c = K_c_coeff * omega_c / (-c~) (paper: 1.8).
        K_B1: Kb_B1 (paper: 5e3/c~, negative: the printed sign, see docs/model.md
            "Eq. 17").
        B1_initial: B1(0).
        tunable_fields: c_tilde and the four gains.

    Raises:
        ValueError: a concrete c_tilde that is not < 0.
    """

    c_tilde: float = -0.36
    K_alpha: float = 1.0
    K_gamma: float = 9.0
    K_c_coeff: float = 1.8  # Kb_c = K_c_coeff * omega_c / (-c~)
    K_B1: float = 5e3 / -0.36
    B1_initial: float = 0.5e-4
    tunable_fields: ClassVar[tuple[str, ...]] = (
        "c_tilde",
        "K_alpha",
        "K_gamma",
        "K_c_coeff",
        "K_B1",
    )

    def __check_init__(self):
        _check_negative("LengthRateLaw.c_tilde", self.c_tilde)

    def modulation(self, p: Params, theta, q, qd, eta):
        """The braces of Eq. 17 minus 1 (zero for unmodulated exponential retrieval).

        Args:
            p: the `Params`.
            theta: true anomaly [rad].
            q: coordinates (8,).
            qd: their rates q' (8,).
            eta: ln(L / L_i).

        Returns:
            The modulation (nondimensional).
        """
        L = p.L_initial * jnp.exp(eta)
        thetadot = orbit_at(p, theta).thetadot
        omega_c2 = p.EA / (p.m_s * L * thetadot**2)
        C1s = 3.0 / omega_c2  # = 3 m_s L thetadot^2 / EA
        Kc = self.K_c_coeff * jnp.sqrt(omega_c2) / (-jnp.asarray(self.c_tilde))
        return -(
            self.K_alpha * qd[0]
            + self.K_gamma * qd[1] ** 2
            + Kc * (q[6] - C1s)
            + self.K_B1 * (q[4] ** 2 - jnp.asarray(self.B1_initial) ** 2)
        )

    def eta_prime(self, p: Params, theta, q, qd, eta):
        return jnp.asarray(self.c_tilde) * (1.0 + self.modulation(p, theta, q, qd, eta))

    def nominal_theta(self, p: Params):
        return p.eta_final / jnp.asarray(self.c_tilde)


class Mixed(AbstractSchedule):
    """The paper's mixed strategy: Eq. 17, then exponential, then uniform retrieval.

    Eq. 17 for L > L1, unmodulated exponential for L2 < L <= L1, uniform (constant L')
    for L <= L2.  Continuity of eta' ("care is taken", paper): at L1 the Eq.-17
    modulation is ramped out with a C^1 smoothstep over L1 < L < L1 + ramp_length, so
    eta' -> c~ exactly at L1; at L2 the uniform law eta' = c~ L2 / L equals c~, so eta' is
    continuous there (eta'' jumps from 0 to -c~^2, which is unavoidable).  All lengths
    [m] and gains are array leaves.

    Attributes:
        law: the `LengthRateLaw` of Eq. 17 (its c_tilde is used throughout).
        L1: end of the Eq. 17 phase [m].
        L2: start of the uniform phase [m].
        ramp_length: the smoothstep's width above L1 [m].
        tunable_fields: L1, L2 and the law's tunable fields.

    Raises:
        ValueError: with all of L1, L2, ramp_length concrete: L2 >= L1 or ramp_length
            <= 0.
    """

    law: LengthRateLaw = eqx.field(default_factory=LengthRateLaw)
    L1: float = 20e3
    L2: float = 10e3
    ramp_length: float = 2e3
    tunable_fields: ClassVar[tuple[str, ...]] = (
        "L1",
        "L2",
        "law.c_tilde",
        "law.K_alpha",
        "law.K_gamma",
        "law.K_c_coeff",
        "law.K_B1",
    )

    def __check_init__(self):
        if all(is_concrete(v) for v in (self.L1, self.L2, self.ramp_length)):
            if not np.all(np.asarray(self.L2) < np.asarray(self.L1)):
                raise ValueError(f"Mixed.L2 must be < L1, got L2={self.L2!r}, L1={self.L1!r}")
            if not np.all(np.asarray(self.ramp_length) > 0):
                raise ValueError("Mixed.ramp_length must be > 0")

    def eta_prime(self, p: Params, theta, q, qd, eta):
        c = jnp.asarray(self.law.c_tilde)
        L = p.L_initial * jnp.exp(eta)
        x = jnp.clip((L - self.L1) / self.ramp_length, 0.0, 1.0)
        w = x * x * (3.0 - 2.0 * x)  # smoothstep: 0 at L1, 1 at L1 + ramp
        modulated = c * (1.0 + w * self.law.modulation(p, theta, q, qd, eta))
        uniform = Uniform(c_tilde=c, L_ref=self.L2).eta_prime(p, theta, q, qd, eta)
        return jnp.where(L > self.L1, modulated, jnp.where(L > self.L2, c, uniform))

    def nominal_theta(self, p: Params):
        c = -jnp.asarray(self.law.c_tilde)
        exp_part = jnp.log(p.L_initial / self.L2) / c
        return exp_part + (self.L2 - p.L_final) / (c * self.L2)
