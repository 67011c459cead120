"""The optimal-thrust problem of one retrieval: open-loop thrust histories that minimize the
impulse under the requirements the tuned gains meet (module docstring of
`tether_jax.optimal`)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import (
    L_ON_ALWAYS,
    THRUST_ROWS,
    Params,
    Scenario,
    ThrustHistory,
    ThrustLimit,
    nd_groups_at_length,
    unpack,
)
from ..model.linear import zero_gains
from ..solve import SolverConfig, float_leaves_as_arrays, simulate
from ..tuning import GradConfig, Objective, solve_case

END_NAMES = ("alpha_rad", "gamma_rad", "alpha_rate", "gamma_rate", "A_amplitude", "B_amplitude")


END_UNITS = {
    "alpha_rad": "rad",
    "gamma_rad": "rad",
    "alpha_rate": "rad/rad",
    "gamma_rate": "rad/rad",
    "A_amplitude": "-",
    "B_amplitude": "-",
}


# the least bound of each end quantity: where the paper's gains end closer to zero than
# this, the bound is this (a bound of 1e-9 rad would make the problem about hitting a
# phase of an oscillation exactly, not about holding the attitude)
END_FLOORS = {
    "alpha_rad": math.radians(0.05),
    "gamma_rad": math.radians(0.05),
    "alpha_rate": 1e-3,
    "gamma_rate": 1e-3,
    "A_amplitude": 1e-5,
    "B_amplitude": 1e-5,
}


CONSTRAINTS = ("tension", "complete", *END_NAMES)


def end_values(q, qd, mode_rates) -> dict:
    """The end state the requirements bound (jit-safe).

    The transverse amplitudes are phase-free: for each plane the root of
    sum_i (q_i^2 + (q_i' / omega_i)^2) over its two modes (the amplitude of a harmonic
    oscillation at omega_i whatever its phase; the coordinate alone would let a run end
    at a zero crossing of a large oscillation).

    Args:
        q: the coordinates (8,) at L_final.
        qd: their rates d/dtheta (8,).
        mode_rates: (2,) omega_1, omega_2 [rad/rad]: the transverse modes' frequencies
            per radian of orbit (`mode_rates`).

    Returns:
        {name: value} for `END_NAMES`: |alpha - pi|, |gamma| [rad], |alpha'|, |gamma'|
        [rad/rad], the A and B amplitudes [-].
    """
    w1, w2 = mode_rates[0], mode_rates[1]

    def amp(i):  # i: the first of the plane's two coordinates
        return jnp.sqrt(q[i] ** 2 + (qd[i] / w1) ** 2 + q[i + 1] ** 2 + (qd[i + 1] / w2) ** 2)

    return {
        "alpha_rad": jnp.abs(q[0] - jnp.pi),
        "gamma_rad": jnp.abs(q[1]),
        "alpha_rate": jnp.abs(qd[0]),
        "gamma_rate": jnp.abs(qd[1]),
        "A_amplitude": amp(2),
        "B_amplitude": amp(4),
    }


def mode_rates(params: Params, q_end) -> np.ndarray:
    """omega_i = i pi Omega sqrt(C1) at L_final: the taut string's transverse frequencies.

    A3-A6 have the stiffness pi^2 Omega^2 i^2 (C1 + O(C2)) (Omega^2 = EA / (rho_t L^2
    thetadot^2), C1 the mean strain); the eta' terms of the rows are small beside it.
    Evaluated on a circular orbit (`nd_groups_at_length`).

    Args:
        params: the physical parameters (L_final).
        q_end: the coordinates (8,) at L_final of the reference run (C1 > 0).

    Returns:
        (2,) [rad/rad].
    """
    Omega = float(np.asarray(nd_groups_at_length(params, float(params.L_final))["Omega"]))
    c1 = max(float(np.asarray(q_end)[6]), 1e-12)
    return np.array([1.0, 2.0]) * math.pi * Omega * math.sqrt(c1)


def end_bounds(reference_end: dict) -> dict:
    """The bound of each end quantity: the reference's value, at least `END_FLOORS`.

    Args:
        reference_end: {name: value} of `end_values` for the reference run (the paper's
            gains), floats.

    Returns:
        {name: bound} (floats, the units of `END_UNITS`).
    """
    return {n: max(float(reference_end[n]), END_FLOORS[n]) for n in END_NAMES}


class Problem(eqx.Module):
    """One optimal-thrust problem, everything the compiled loss needs.

    Build with `problem`.

    Attributes:
        params: the physical parameters.
        scenario: the scenario with the thrust to optimize: its control's gains zero
            (open loop) or kept (feedforward plus feedback), fired over the whole
            retrieval, the hard clip (inactive: the history stays inside +-T_max), and a
            `ThrustHistory` whose values are replaced by the optimizer's.
        objective: the tuning `Objective` whose impulse smoothing and tension integral the
            loss uses (its tension floor is the required floor plus `tension_margin`).
        config: the `GradConfig` of the differentiable solve.
        bounds: (len(END_NAMES),) the end-state bounds the loss uses, in the order of
            `END_NAMES` (the required ones times 1 - end_margin).
        mode_rates: (2,) the transverse frequencies of `end_values` [rad/rad].
        impulse_scale: the impulse [N s] that scales the objective (the reference's).
        tension_eps: the allowed log1p(int (e^{z0} + e^{z1}) dtheta / W) (`constraints`).
    """

    params: Params
    scenario: Scenario
    objective: Objective
    config: GradConfig
    bounds: jax.Array
    mode_rates: jax.Array
    impulse_scale: jax.Array
    tension_eps: jax.Array

    @property
    def n_knots(self) -> int:
        """The knots per thruster."""
        return int(np.shape(self.scenario.control.feedforward.s_knots)[0])

    @property
    def thrust_limit(self) -> float:
        """T_max [N]."""
        return float(self.params.thrust_limit)

    def with_values(self, values) -> Scenario:
        """The scenario with the history's knot values set.

        Args:
            values: (3, n_knots) [N].

        Returns:
            The `Scenario`.
        """
        return eqx.tree_at(lambda s: s.control.feedforward.values, self.scenario, values)


def open_loop_scenario(scenario: Scenario, s_knots, *, feedback: bool):
    """The scenario with a zero `ThrustHistory` on the given knots in s = ln(L_i / L).

    Args:
        scenario: the scenario (its schedule, initial state and options are kept).
        s_knots: (n,) strictly increasing knots.
        feedback: keep the scenario's gains (feedforward plus feedback) or zero them
            (open loop: the history is the whole thrust).

    Returns:
        The `Scenario`: thrusters fire over the whole retrieval (`L_ON_ALWAYS`), with
        the paper's hard clip.
    """
    ctl = scenario.control
    gains = ctl.gains if feedback else zero_gains()
    knots = jnp.asarray(s_knots, float)
    control = dataclasses.replace(
        ctl,
        gains=gains,
        L_on=L_ON_ALWAYS,
        limit=ThrustLimit(),
        gate_width=None,
        feedforward=ThrustHistory(knots, jnp.zeros((3, knots.shape[0]))),
    )
    return eqx.tree_at(lambda s: s.control, scenario, control)


def knots_uniform_in_time(result, params: Params, n_knots: int) -> np.ndarray:
    """n knots in s at equal steps of the time of a run (its first and last length).

    Where the schedule reels in fast (the Eq. 17 phase of Fig. 4), knots uniform in s
    are far apart in time; these place the resolution where the thrust acts for longest.

    Args:
        result: a `Result` of `simulate` reaching L_final (its history: t and L).
        params: its parameters (L_initial, L_final).
        n_knots: the knots (>= 2).

    Returns:
        (n_knots,) strictly increasing knots from 0 to ln(L_i / L_final).
    """
    h = result.history
    L = np.asarray(h["L"], float)
    ok = np.isfinite(L)
    t = np.asarray(h["t"], float)[ok]
    s = np.log(float(params.L_initial) / L[ok])
    s_final = float(np.log(float(params.L_initial) / float(params.L_final)))
    s = np.maximum.accumulate(s)  # monotone in time (a retrieval: L decreases)
    knots = np.interp(np.linspace(t[0], t[-1], n_knots), t, s)
    knots[0], knots[-1] = 0.0, s_final
    for i in range(1, n_knots):  # strictly increasing (flat stretches of the schedule)
        knots[i] = max(knots[i], knots[i - 1] + 1e-9 * s_final)
    return knots


def problem(
    params: Params,
    scenario: Scenario,
    *,
    n_knots: int = 48,
    reference_end: dict,
    reference_q_end,
    reference_impulse_Ns: float,
    floor_N: float = 0.2,
    tension_margin_N: float = 0.05,
    tension_temperature_N: float = 0.02,
    tension_eps: float = 0.05,
    impulse_smoothing_N: float = 0.05,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    checkpoints: int | None = 100,
    feedback: bool = False,
    s_knots=None,
    end_margin: float = 0.01,
) -> Problem:
    """Build a `Problem` (validated here, at the Python boundary).

    Args:
        params: the physical parameters.
        scenario: the scenario whose schedule and initial state the thrust works with.
        n_knots: knots per thruster (>= 2).
        reference_end: `end_values` of the reference run (floats): the end-state bounds
            are these, at least `END_FLOORS`.
        reference_q_end: the reference's coordinates (8,) at L_final (`mode_rates`).
        reference_impulse_Ns: the reference's total impulse [N s] (> 0): the objective's
            unit.
        floor_N: the tension floor [N] both end tensions must stay above.
        tension_margin_N: the loss's floor is floor_N + this [N] (>= 0): the soft
            constraint keeps the exact minimum above floor_N.
        tension_temperature_N: tau [N] of the tension soft minimum (> 0).
        tension_eps: the allowed log1p(int (e^{z0} + e^{z1}) dtheta / W) (> 0): about
            the share of W spent within a few tau of floor_N + tension_margin_N.
        impulse_smoothing_N: the first delta [N] of |T| ~ sqrt(T^2 + delta^2) - delta (the
            loop lowers it: `OptimalSettings.smoothing`).
        rtol: the solve's relative tolerance.
        atol: its absolute tolerance.
        checkpoints: of the checkpointed adjoint (None: diffrax's default).
        feedback: keep the scenario's gains (feedforward plus feedback).
        end_margin: the loss's end bounds are (1 - end_margin) x the required ones (in
            [0, 1)): the optimizer aims inside them, so that the exact re-simulation
            (another solver, in theta) meets the required ones.
        s_knots: the knots in s = ln(L_i / L) (None: n_knots uniform from 0 to
            ln(L_i / L_final); e.g. `knots_uniform_in_time`); their count overrides
            n_knots.

    Returns:
        The `Problem`.

    Raises:
        ValueError: an argument out of range.
    """
    if n_knots < 2:
        raise ValueError(f"n_knots must be >= 2, got {n_knots!r}")
    if not reference_impulse_Ns > 0:
        raise ValueError(f"reference_impulse_Ns must be > 0, got {reference_impulse_Ns!r}")
    if not tension_margin_N >= 0:
        raise ValueError(f"tension_margin_N must be >= 0, got {tension_margin_N!r}")
    if not tension_eps > 0:
        raise ValueError(f"tension_eps must be > 0, got {tension_eps!r}")
    if not 0 <= end_margin < 1:
        raise ValueError(f"end_margin must be in [0, 1), got {end_margin!r}")
    missing = [n for n in END_NAMES if n not in reference_end]
    if missing:
        raise ValueError(f"reference_end lacks {', '.join(missing)}")
    s_final = float(np.log(float(params.L_initial) / float(params.L_final)))
    knots = np.linspace(0.0, s_final, n_knots) if s_knots is None else np.asarray(s_knots, float)
    sc = open_loop_scenario(scenario, knots, feedback=feedback)
    objective = Objective(
        tension_floor=floor_N + tension_margin_N,
        tension_temperature=tension_temperature_N,
        impulse_smoothing=impulse_smoothing_N,
    )
    config = GradConfig(
        rtol=rtol, atol=atol, checkpoints=checkpoints, clip_sharpness=None, gate_width=None
    )
    b = end_bounds(reference_end)
    # arrays, not Python floats: one compiled program for every length, scenario value
    # and problem of the same shapes (`eqx.filter_jit` makes Python floats static)
    params, sc, objective, config = float_leaves_as_arrays(params, sc, objective, config)
    return Problem(
        params=params,
        scenario=sc,
        objective=objective,
        config=config,
        bounds=(1.0 - end_margin) * jnp.asarray([b[n] for n in END_NAMES]),
        mode_rates=jnp.asarray(mode_rates(params, reference_q_end)),
        impulse_scale=jnp.asarray(float(reference_impulse_Ns)),
        tension_eps=jnp.asarray(float(tension_eps)),
    )


def constraints(m: dict, prob: Problem) -> jax.Array:
    """The constraint functions, feasible where <= 0, in the order of `CONSTRAINTS`.

    - tension: log1p(I / W) - eps, I = int (e^{z0} + e^{z1}) dtheta with
      z = (floor + margin - tension) / tau (the tuning objective's integral): ~0 while
      both end tensions stay a few tau above floor + margin, about (time near it) / W
      once they come close.
    - complete: (s_final - s_end) / s_final: 0 when the retrieval reaches L_final, > 0
      when the slack event stopped it.
    - each end quantity x of `END_NAMES`: x / bound - 1 (x >= 0; linear, not squared:
      the bounds span four decades and a square would make the small ones stiff).

    Args:
        m: the dict of `tuning.solve_case`.
        prob: the `Problem`.

    Returns:
        (len(CONSTRAINTS),) values.
    """
    c_t = jnp.log1p(m["tension_integral_rad"] / prob.objective.tension_window) - prob.tension_eps
    c_l = (m["s_final"] - m["s_end"]) / m["s_final"]
    e = end_values(m["final_q"], m["final_qd"], prob.mode_rates)
    c_e = jnp.stack([e[n] for n in END_NAMES]) / prob.bounds - 1.0
    return jnp.concatenate([jnp.stack([c_t, c_l]), c_e])


def evaluate(values, prob: Problem, smoothing=None):
    """Objective and constraints of knot values (pure; jit/grad-safe).

    Args:
        values: (3, n_knots) knot thrusts [N].
        prob: the `Problem`.
        smoothing: delta [N] of the smooth |T| (None: the problem's).

    Returns:
        (f, c, m): the impulse over the reference's (smooth |T|), the `constraints` and
        the dict of `solve_case`.
    """
    obj = prob.objective
    if smoothing is not None:
        obj = eqx.tree_at(lambda o: o.impulse_smoothing, obj, smoothing)
    m = solve_case(prob.params, prob.with_values(values), obj, prob.config)
    return m["impulse_Ns"] / prob.impulse_scale, constraints(m, prob), m


def augmented_lagrangian(values, multipliers, penalty, prob: Problem, smoothing):
    """The augmented Lagrangian of the inequality-constrained problem (Rockafellar's form).

    Phi = f + sum_i (rho / 2) (max(0, c_i + lambda_i / rho)^2 - (lambda_i / rho)^2).

    Args:
        values: (3, n_knots) knot thrusts [N].
        multipliers: (len(CONSTRAINTS),) lambda_i >= 0.
        penalty: rho > 0.
        prob: the `Problem`.
        smoothing: delta [N].

    Returns:
        (Phi, (f, c, m)).
    """
    f, c, m = evaluate(values, prob, smoothing)
    return lagrangian_value(f, c, multipliers, penalty), (f, c, m)


def lagrangian_value(f, c, multipliers, penalty):
    """Phi = f + sum_i (rho / 2) (max(0, c_i + lambda_i / rho)^2 - (lambda_i / rho)^2).

    Args:
        f: the objective.
        c: (k,) constraint values (feasible <= 0).
        multipliers: (k,) lambda_i >= 0.
        penalty: rho > 0.

    Returns:
        Phi (jit/grad-safe).
    """
    shifted = jnp.maximum(0.0, c + multipliers / penalty)
    return f + 0.5 * penalty * jnp.sum(shifted**2 - (multipliers / penalty) ** 2)


def update_multipliers(multipliers, c, penalty):
    """lambda_i <- max(0, lambda_i + rho c_i) (the first-order multiplier update).

    Args:
        multipliers: (k,) lambda.
        c: (k,) constraint values.
        penalty: rho.

    Returns:
        (k,) the new multipliers.
    """
    return np.maximum(0.0, np.asarray(multipliers) + float(penalty) * np.asarray(c))


def reference_run(params: Params, scenario: Scenario, config: SolverConfig | None = None):
    """The feedback law's own retrieval (the reference of bounds and objective scale).

    Args:
        params: the physical parameters.
        scenario: the scenario with its gains.
        config: the `SolverConfig` (default: its defaults).

    Returns:
        (summary floats, `end_values` floats, the `Result`); the end values with the
        `mode_rates` of this run's own end state.
    """
    r = simulate(params, scenario, config=config or SolverConfig())
    q, _, _ = unpack(r.final_state)
    return _summary_and_end(r, mode_rates(params, q))


def _summary_and_end(r, rates):
    q, qd, _ = unpack(r.final_state)
    summary = {k: float(np.asarray(v)) for k, v in r.summary.items()}
    end = {k: float(np.asarray(v)) for k, v in end_values(q, qd, jnp.asarray(rates)).items()}
    return summary, end, r


def resimulate(prob: Problem, values, config: SolverConfig | None = None):
    """The history re-simulated with the exact model: `simulate`, |T| exact, hard clip.

    Args:
        prob: the `Problem`.
        values: (3, n_knots) knot thrusts [N].
        config: the `SolverConfig` (default: its defaults).

    Returns:
        (summary floats, `end_values` floats (the problem's `mode_rates`), the `Result`).
    """
    sc = prob.with_values(jnp.asarray(values))
    r = simulate(prob.params, sc, config=config or SolverConfig())
    return _summary_and_end(r, prob.mode_rates)


def history_on_knots(result, params: Params, s_knots) -> np.ndarray:
    """A run's thrusts as knot values: the mean over each knot's cell in s.

    The cell of knot k is [s_k - h_k/2, s_k + h_k/2] (h from the neighbouring knots); a
    cell without a saved point takes the thrust interpolated at its knot.  The mean, not
    the value at the knot: the feedback thrusts oscillate faster than a grid of ~50 knots.

    Args:
        result: a `Result` of `simulate` (its history: L and the applied thrusts).
        params: its parameters (L_initial).
        s_knots: (n,) knots in s = ln(L_i / L).

    Returns:
        (3, n) [N].
    """
    h = result.history
    L = np.asarray(h["L"], float)
    ok = np.isfinite(L)
    s = np.log(float(params.L_initial) / L[ok])
    T = np.stack([np.asarray(h[n], float)[ok] for n in THRUST_ROWS])
    knots = np.asarray(s_knots, float)
    edges = np.concatenate([[-np.inf], 0.5 * (knots[1:] + knots[:-1]), [np.inf]])
    out = np.empty((3, knots.size))
    for k in range(knots.size):
        sel = (s >= edges[k]) & (s < edges[k + 1])
        for i in range(3):
            out[i, k] = T[i, sel].mean() if np.any(sel) else np.interp(knots[k], s, T[i])
    return out
