"""THE state layout: one place for the order of the generalized coordinates and of the
integrated state (docs/model.md, "State").

State y (21,) = [q (8), q' (8), eta, t [s], I_alpha, I_gamma, I_c [N s]] with
q = (alpha, gamma, A1, A2, B1, B2, C1, C2) (the paper's order), primes d/dtheta,
eta = ln(L/L_i), t the elapsed time, and I the impulse integral of |T| per thruster.
"""

from __future__ import annotations

import jax.numpy as jnp

ALPHA, GAMMA, A1, A2, B1, B2, C1, C2 = range(8)


COORDINATES = ("alpha", "gamma", "A1", "A2", "B1", "B2", "C1", "C2")


N_STATE = 21


Q = slice(0, 8)


QD = slice(8, 16)


ETA, TIME = 16, 17


IMPULSE = slice(18, 21)


THRUSTERS = ("alpha", "gamma", "c")


def unpack(y):
    """Split a state into its coordinates, their rates and eta.

    Args:
        y: a state (N_STATE,).

    Returns:
        (q (8,), q' (8,), eta).
    """
    return y[Q], y[QD], y[ETA]


def length(p, eta):
    """The unstretched length L = L_initial exp(eta).

    Args:
        p: the `Params`.
        eta: ln(L / L_initial).

    Returns:
        L [m].
    """
    return p.L_initial * jnp.exp(eta)


def initial_state(q0, qd0=None, dtype=jnp.float64):
    """The initial state, with eta = t = impulses = 0.

    Args:
        q0: initial coordinates (8,).
        qd0: initial rates q0' (8,) (default zeros).
        dtype: the state's dtype.

    Returns:
        y0 (N_STATE,).
    """
    q0 = jnp.asarray(q0, dtype=dtype)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.asarray(qd0, dtype=dtype)
    return jnp.concatenate([q0, qd0, jnp.zeros((5,), dtype=dtype)])
