"""Open-loop (feedforward) thrust histories: T(s) on a grid in s = ln(L_i / L).

A `ThrustHistory` adds to the thrusts of the feedback laws (Eqs. 13, 15, 16) before
saturation and the switch-on at L_on (`_system.raw_thrusts`).  It is what the
optimal-thrust problem (`tether_jax.optimal`) optimizes: with zero gains it is the
whole thrust, with the paper's gains a feedforward on top of their feedback.

The history is continuous and piecewise linear between its knots (`jnp.interp`), held
constant beyond the first and the last knot.  Piecewise linear, not a spline, so that
knot values inside [-T_max, T_max] give a thrust inside it everywhere (the interpolant
is a convex combination of two knots): the box constraint of the optimal problem is met
exactly by projecting the knot values, and the saturation never acts on it.  The
kinks cost the adaptive solver a few rejected steps per knot (a grid of ~100 knots
against ~10^4 steps of a retrieval).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._validate import is_concrete

THRUST_ROWS = ("T_alpha", "T_gamma", "T_c")


class ThrustHistory(eqx.Module):
    """Open-loop thrusts on a grid in s = ln(L_i / L) (L_i: `Params.L_initial`).

    Calling it with eta = ln(L / L_i) returns (T_alpha, T_gamma, T_c) (3,) [N].

    Attributes:
        s_knots: (n,) strictly increasing knots in s = ln(L_i / L) [-], n >= 2.
        values: (3, n) thrusts at the knots [N], rows `THRUST_ROWS`.

    Raises:
        ValueError: at construction (concrete values only), knots not 1-D with >= 2
            strictly increasing finite entries, or values not finite of shape (3, n).
    """

    s_knots: jax.Array
    values: jax.Array

    def __check_init__(self):
        if is_concrete(self.s_knots):
            s = np.asarray(self.s_knots, float)
            if s.ndim != 1 or s.size < 2:
                raise ValueError(
                    f"ThrustHistory.s_knots must be 1-D with >= 2 knots, got {s.shape}"
                )
            if not np.all(np.isfinite(s)) or not np.all(np.diff(s) > 0):
                raise ValueError("ThrustHistory.s_knots must be finite and strictly increasing")
        if is_concrete(self.values) and is_concrete(self.s_knots):
            v = np.asarray(self.values, float)
            n = np.shape(self.s_knots)[-1]
            if v.shape[-2:] != (3, n):
                raise ValueError(
                    f"ThrustHistory.values must have shape (3, {n}) (T_alpha, T_gamma, T_c "
                    f"at each knot), got {v.shape}"
                )
            if not np.all(np.isfinite(v)):
                raise ValueError("ThrustHistory.values must be finite")

    def __call__(self, eta):
        s = -eta  # s = ln(L_i / L)
        return jnp.stack([jnp.interp(s, self.s_knots, self.values[i]) for i in range(3)])


def uniform_history(s_final: float, n_knots: int, values=None) -> ThrustHistory:
    """A history on n uniform knots from s = 0 (L_i) to s_final (L_final).

    Args:
        s_final: ln(L_i / L_final) [-], > 0.
        n_knots: the number of knots per thruster, >= 2.
        values: (3, n_knots) [N]; None: zero thrust.

    Returns:
        The `ThrustHistory`.

    Raises:
        ValueError: s_final <= 0 or n_knots < 2 (and the checks of `ThrustHistory`).
    """
    if not s_final > 0:
        raise ValueError(f"s_final must be > 0, got {s_final!r}")
    if n_knots < 2:
        raise ValueError(f"n_knots must be >= 2, got {n_knots!r}")
    s = jnp.linspace(0.0, float(s_final), int(n_knots))
    v = jnp.zeros((3, int(n_knots))) if values is None else jnp.asarray(values, float)
    return ThrustHistory(s, v)
