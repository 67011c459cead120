"""Retrievals with the assumed-modes tether (`model.assumed_modes_system`: any number of
modes, equations by autodiff): one diffrax solve with the final-length and slack events,
every accepted step saved, and the quantities of `simulate`'s summary computed from the
steps (issue 17).

It is a separate, simpler path than `simulate` (whose state layout, monitors and
segments are A1-A8's): the extrema (minimum tension, peak rotations) are taken over the
accepted steps rather than sampled inside them, and the mean tension below 3 km is the
theta-average over the steps (the trapezoid rule), so a comparison between mode counts
uses this path for every count, A1-A8's `simulate` beside it.
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import Params, Scenario, System
from ..model import assumed_modes as am
from ..model import assumed_modes_system as ams
from ._events import make_event
from ._monitor import FLOOR_REGION_M
from ._simulate import SolverConfig, inputs_valid
from ._solvers import as_solver
from ._status import Status

# the event time's Newton tolerances [rad] (those of the full A1-A8 model)
EVENT_ROOT_TOL = (1e-10, 1e-12)
_DT0 = 1e-3  # first step [rad]


def _system(params: Params, scenario: Scenario) -> System:
    return System(params, scenario.control, scenario.schedule, scenario.options)


def _field(modes: am.ModeCounts):
    def f(theta, y, sys):
        return ams.vector_field_and_thrusts(theta, y, sys, modes)[0]

    return f


def _events(sys: System, modes: am.ModeCounts):
    _, _, eta_i, _, _ = ams._slices(modes)

    def reached(t, y, args, **kw):
        return y[eta_i] - args.params.eta_final

    def slack(t, y, args, **kw):
        return ams.slack_measure(y[: modes.size], modes, args.options)

    return make_event((reached, slack), EVENT_ROOT_TOL)


def _diffeqsolve(params, scenario, cfg, modes: am.ModeCounts, t1, solver, saveat, **kw):
    """The one diffrax solve of an assumed-modes retrieval from the scenario's start."""
    sys = _system(params, scenario)
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_field(modes)),
        solver,
        t0=0.0,
        t1=t1,
        dt0=_DT0,
        y0=ams.initial_state(scenario.q0, scenario.qd0, modes),
        args=sys,
        saveat=saveat,
        stepsize_controller=diffrax.PIDController(rtol=cfg.rtol, atol=cfg.atol),
        max_steps=cfg.max_steps,
        **kw,
    )


@eqx.filter_jit
def _solve_steps(params, scenario, cfg, modes: am.ModeCounts):
    t1 = cfg.t1_factor * scenario.schedule.nominal_theta(params)
    sys = _system(params, scenario)
    sol = _diffeqsolve(
        params,
        scenario,
        cfg,
        modes,
        t1,
        as_solver(cfg.solver),
        diffrax.SaveAt(steps=True),
        event=_events(sys, modes),
        throw=False,
    )
    ev = sol.event_mask
    # an event whose Newton root find did not converge still ends the run there (as in
    # `simulate`: the crossing was bracketed by the last step)
    root_failed = (sol.result == diffrax.RESULTS.nonlinear_max_steps_reached) | (
        sol.result == diffrax.RESULTS.nonlinear_divergence
    )
    ok = diffrax.is_okay(sol.result) | (root_failed & (ev[0] | ev[1]))
    status = jnp.where(
        ~ok,
        Status.SOLVER_FAILURE,
        jnp.where(
            ev[1],
            Status.SLACK,
            jnp.where(ev[0], Status.REACHED_FINAL_LENGTH, Status.INCOMPLETE),
        ),
    )
    status = jnp.where(inputs_valid(params, scenario), status, Status.INVALID_INPUT)
    return status.astype(jnp.int32), sol.ts, sol.ys, sol.stats["num_steps"]


def _thrusts(params, scenario, modes, ts, ys):
    sys = _system(params, scenario)

    def one(t, y):
        return ams.vector_field_and_thrusts(t, y, sys, modes)[1]

    return jax.vmap(one)(ts, ys)


_thrusts_jit = eqx.filter_jit(_thrusts)


class AssumedModesRun(eqx.Module):
    """One assumed-modes retrieval (`simulate_assumed_modes`).

    Attributes:
        modes: the `ModeCounts`.
        status: a `Status` code.
        summary: floats (SI), the names of `simulate`'s summary where they apply
            (`ASSUMED_MODES_SUMMARY_NAMES`).
        history: NumPy arrays on the accepted steps: theta [rad], t [s], L [m],
            alpha_minus_pi, gamma [rad], tension_shuttle, tension_subsatellite [N],
            T_alpha, T_gamma, T_c [N], and the coordinates (`assumed_modes.coordinate_names`).
        steps: the solver's steps.
    """

    modes: am.ModeCounts = eqx.field(static=True)
    status: int
    summary: dict
    history: dict
    steps: int


ASSUMED_MODES_SUMMARY_NAMES = (
    "retrieval_time_s",
    "final_length_m",
    "impulse_alpha_Ns",
    "impulse_gamma_Ns",
    "impulse_c_Ns",
    "impulse_total_Ns",
    "min_tension_N",
    "min_tension_below_3km_N",
    "mean_tension_below_3km_N",
    "slack_length_m",
    "max_abs_alpha_minus_pi_rad",
    "max_abs_gamma_rad",
    "final_abs_alpha_minus_pi_rad",
    "final_abs_gamma_rad",
)


def simulate_assumed_modes(
    params: Params,
    scenario: Scenario,
    modes: am.ModeCounts,
    cfg: SolverConfig | None = None,
) -> AssumedModesRun:
    """One retrieval of `scenario` with the assumed-modes tether of `modes`.

    The scenario's eight initial coordinates start the first two modes (the higher
    ones at 0: `assumed_modes_system.initial_state`); its schedule, control and options
    act as in `simulate` (`assumed_modes_system`, module docstring).

    Args:
        params: the physical parameters (circular orbit).
        scenario: the `Scenario`.
        modes: the `assumed_modes.ModeCounts`.
        cfg: the `SolverConfig` (its solver, tolerances, max_steps and t1_factor; the
            default one).

    Returns:
        The `AssumedModesRun`.

    Raises:
        ValueError: what the assumed-modes retrieval does not model
            (`assumed_modes_system.check_supported`), or modes not a `ModeCounts`.
    """
    if not isinstance(modes, am.ModeCounts):
        raise ValueError(f"modes must be an assumed_modes.ModeCounts, got {modes!r}")
    cfg = cfg or SolverConfig()
    ams.check_supported(_system(params, scenario))
    status, ts, ys, steps = _solve_steps(params, scenario, cfg, modes)
    ts, ys = np.asarray(ts), np.asarray(ys)
    keep = np.isfinite(ts)
    ts, ys = ts[keep], ys[keep]
    T = np.asarray(_thrusts_jit(params, scenario, modes, jnp.asarray(ts), jnp.asarray(ys)))
    history = _history(params, modes, ts, ys, T)
    return AssumedModesRun(
        modes=modes,
        status=int(status),
        summary=_summary(modes, int(status), ys, history),
        history=history,
        steps=int(steps),
    )


def _history(params, modes, ts, ys, T) -> dict:
    s = modes.size
    q = ys[:, :s]
    e0, e1 = np.asarray(jax.vmap(lambda x: ams.end_strains(x, modes))(jnp.asarray(q)))
    EA = float(params.EA)
    h = {
        "theta": ts,
        "t": ys[:, 2 * s + 1],
        "L": float(params.L_initial) * np.exp(ys[:, 2 * s]),
        "alpha_minus_pi": q[:, 0] - math.pi,
        "gamma": q[:, 1],
        "tension_shuttle": EA * e0,
        "tension_subsatellite": EA * e1,
        "T_alpha": T[:, 0],
        "T_gamma": T[:, 1],
        "T_c": T[:, 2],
    }
    for i, name in enumerate(am.coordinate_names(modes)[2:]):
        h[name] = q[:, 2 + i]
    return h


def _summary(modes, status: int, ys, h: dict) -> dict:
    s = modes.size
    ts = h["theta"]
    tmin = np.minimum(h["tension_shuttle"], h["tension_subsatellite"])
    below = h["L"] < FLOOR_REGION_M
    mean_end = 0.5 * (h["tension_shuttle"] + h["tension_subsatellite"])
    if below.sum() >= 2:
        th = ts[below]
        mean_below = float(np.trapezoid(mean_end[below], th) / (th[-1] - th[0]))
        min_below = float(tmin[below].min())
    else:
        mean_below = min_below = math.nan
    y_end = ys[-1]
    imp = y_end[2 * s + 2 : 2 * s + 5]
    L_end = float(h["L"][-1])
    return {
        "retrieval_time_s": float(y_end[2 * s + 1]),
        "final_length_m": L_end,
        "impulse_alpha_Ns": float(imp[0]),
        "impulse_gamma_Ns": float(imp[1]),
        "impulse_c_Ns": float(imp[2]),
        "impulse_total_Ns": float(imp.sum()),
        "min_tension_N": float(tmin.min()),
        "min_tension_below_3km_N": min_below,
        "mean_tension_below_3km_N": mean_below,
        "slack_length_m": L_end if status == Status.SLACK else math.nan,
        "max_abs_alpha_minus_pi_rad": float(np.abs(h["alpha_minus_pi"]).max()),
        "max_abs_gamma_rad": float(np.abs(h["gamma"]).max()),
        "final_abs_alpha_minus_pi_rad": float(abs(h["alpha_minus_pi"][-1])),
        "final_abs_gamma_rad": float(abs(h["gamma"][-1])),
    }


def assumed_modes_state_at(
    params: Params,
    scenario: Scenario,
    modes: am.ModeCounts,
    theta1,
    cfg: SolverConfig | None = None,
):
    """The assumed-modes retrieval state at theta1 (no events): pure, and safe under
    `jax.jit`, `jax.vmap` and `jax.grad` (diffrax's own solver steps, the checkpointed
    adjoint).  For gradients and batches of a retrieval window; `simulate_assumed_modes`
    runs whole retrievals.

    Args:
        params: the physical parameters.
        scenario: the `Scenario`.
        modes: the `ModeCounts` (static).
        theta1: the end of the window [rad].
        cfg: the `SolverConfig` (tolerances, max_steps; its solver is used in its
            differentiable form, `as_solver(..., differentiable=True)`).

    Returns:
        y(theta1) (`assumed_modes_system.state_size(modes)`,): the coordinates, rates,
        eta, the time [s] and the impulses [N s].
    """
    cfg = cfg or SolverConfig()
    sol = _diffeqsolve(
        params,
        scenario,
        cfg,
        modes,
        theta1,
        as_solver(cfg.solver, differentiable=True),
        diffrax.SaveAt(t1=True),
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
    )
    return sol.ys[-1]
