"""Retrieval (length) schedules: eta' = d ln(L/L_i) / d theta as a pure function of the state.

A schedule is an `eqx.Module` with

    eta_prime(params, theta, q, qd, eta) -> eta'
    nominal_theta(params) -> an estimate of the retrieval angle [rad] (sets t1)

eta'' is never written by hand: the vector field differentiates `eta_prime` along
the trajectory with `jax.jvp` (tangent (1, q', q'', eta')), so a state-dependent law
(Eq. 17) contributes its q'' terms to the mass matrix exactly -- no lag, no finite
differences.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .params import Params


class Exponential(eqx.Module):
    """Exponential retrieval L' = c~ L, i.e. eta' = c~ (Fig. 2)."""

    c_tilde: float = -0.36

    def __check_init__(self):
        _check_negative("Exponential.c_tilde", self.c_tilde)

    def eta_prime(self, p: Params, theta, q, qd, eta):
        return jnp.asarray(self.c_tilde) + 0.0 * eta

    def nominal_theta(self, p: Params):
        return p.eta_final / jnp.asarray(self.c_tilde)


class Uniform(eqx.Module):
    """Constant reel-in speed L' = L'_ref (e = 0), i.e. eta'' + eta'^2 = 0.

    eta' = c~ L_ref / L: equals c~ at L = L_ref and grows in magnitude as L shrinks.
    """

    c_tilde: float = -0.36
    L_ref: float = 10e3  # [m]

    def __check_init__(self):
        _check_negative("Uniform.c_tilde", self.c_tilde)

    def eta_prime(self, p: Params, theta, q, qd, eta):
        L = p.L_initial * jnp.exp(eta)
        return jnp.asarray(self.c_tilde) * self.L_ref / L

    def nominal_theta(self, p: Params):
        return (p.L_initial - p.L_final) / (-jnp.asarray(self.c_tilde) * self.L_ref)


def _check_negative(name, v):
    import numpy as np

    from .params import _is_concrete

    if _is_concrete(v) and not np.all(np.asarray(v, float) < 0):
        raise ValueError(f"{name} must be < 0 (retrieval), got {v!r}")
