"""Retrievals with the assumed-modes tether (`model.assumed_modes_system`: any number of
modes, equations by autodiff): one diffrax solve with the final-length and slack events,
every accepted step saved, and the quantities of `simulate`'s summary computed from the
steps (issue 17).

It is a separate, simpler path than `simulate` (whose state layout, monitors and
segments are A1-A8's): the extrema (minimum tension, peak rotations) are taken over the
accepted steps rather than sampled inside them, and the mean tension below 3 km is the
theta-average over the steps (the trapezoid rule), so a comparison between mode counts
uses this path for every count, A1-A8's `simulate` beside it.

`simulate_assumed_modes_batch` is the same retrieval under `vmap` for the sweeps and the
tuning (issue 17, item 4): no saved steps, O(1) memory per member; the same quantities
are folded into running monitors at every accepted step's end (`MonitoredSolver` with
`AM_MONITOR_NAMES`), so its summary equals `simulate_assumed_modes`' to round-off
(tests/test_assumed_modes.py).
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..model import Params, Scenario, System, length
from ..model import assumed_modes as am
from ..model import assumed_modes_system as ams
from ._events import make_event
from ._exported import exported_jit
from ._monitor import FLOOR_REGION_M, NONE, MonitoredSolver
from ._simulate import (
    SolverConfig,
    _check_types,
    _config,
    check_batch,
    float_leaves_as_arrays,
    inputs_valid,
)
from ._solvers import as_solver
from ._status import Status

# the event time's Newton tolerances [rad] (those of the full A1-A8 model)
ASSUMED_MODES_EVENT_ROOT_TOL = (1e-10, 1e-12)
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

    return make_event((reached, slack), ASSUMED_MODES_EVENT_ROOT_TOL)


def _diffeqsolve(
    params, scenario, cfg, modes: am.ModeCounts, t1, solver, saveat, monitors=None, **kw
):
    """The one diffrax solve of an assumed-modes retrieval from the scenario's start;
    with `monitors` (their initial values), those ride after the state (`MonitoredSolver`)
    and the step-size control sees the state only."""
    sys = _system(params, scenario)
    y0 = ams.initial_state(scenario.q0, scenario.qd0, modes)
    field = _field(modes)
    norm = optx.rms_norm
    if monitors is not None:
        n = y0.shape[0]
        y0 = jnp.concatenate([y0, monitors])
        solver = MonitoredSolver(
            solver, n_state=n, update=_monitor_update(modes), step_ends_only=True
        )
        inner = field

        def field(t, y, args):
            return jnp.concatenate([inner(t, y[:n], args), jnp.zeros_like(y[n:])])

        def norm(x):
            return optx.rms_norm(x[:n])

    return diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        solver,
        t0=0.0,
        t1=t1,
        dt0=_DT0,
        y0=y0,
        args=sys,
        saveat=saveat,
        stepsize_controller=diffrax.PIDController(rtol=cfg.rtol, atol=cfg.atol, norm=norm),
        max_steps=cfg.max_steps,
        **kw,
    )


def _retrieval(params, scenario, cfg, modes: am.ModeCounts, saveat, monitors=None):
    """The whole retrieval: to t1_factor times the schedule's nominal angle, stopped by
    the final-length and slack events; (the diffrax solution, its `Status` code)."""
    t1 = cfg.t1_factor * scenario.schedule.nominal_theta(params)
    sys = _system(params, scenario)
    sol = _diffeqsolve(
        params,
        scenario,
        cfg,
        modes,
        t1,
        as_solver(cfg.solver),
        saveat,
        monitors=monitors,
        event=_events(sys, modes),
        throw=False,
    )
    return sol, _status(params, scenario, sol)


@exported_jit
def _solve_steps(params, scenario, cfg, modes: am.ModeCounts):
    sol, status = _retrieval(params, scenario, cfg, modes, diffrax.SaveAt(steps=True))
    return status, sol.ts, sol.ys, sol.stats["num_steps"]


def _status(params, scenario, sol):
    """The `Status` code of an event-stopped solve."""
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
    return status.astype(jnp.int32)


@exported_jit
def _thrusts(params, scenario, modes, ts, ys):
    sys = _system(params, scenario)

    def one(t, y):
        return ams.vector_field_and_thrusts(t, y, sys, modes)[1]

    return jax.vmap(one)(ts, ys)


def _padded_rows(n: int) -> int:
    """The rows `_step_thrusts` evaluates for n steps: the next power of two (at least 1),
    so that runs of similar length share one compiled program instead of one each."""
    return 1 << max(n - 1, 0).bit_length()


def _step_thrusts(params, scenario, modes, ts, ys):
    """The applied thrusts [N] at the saved steps (ts, ys as NumPy arrays, n rows).

    Evaluated on `_padded_rows(n)` rows (the last step repeated), then cut to n.

    Returns:
        (n, 3) NumPy array.
    """
    n = len(ts)
    if n == 0:
        return np.zeros((0, 3))
    pad = _padded_rows(n) - n
    ts_p = np.concatenate([ts, np.repeat(ts[-1:], pad)])
    ys_p = np.concatenate([ys, np.repeat(ys[-1:], pad, axis=0)])
    return np.asarray(_thrusts(params, scenario, modes, jnp.asarray(ts_p), jnp.asarray(ys_p)))[:n]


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
    "retrieval_angle_rad",
    "orbits",
    "final_length_m",
    "impulse_alpha_Ns",
    "impulse_gamma_Ns",
    "impulse_c_Ns",
    "impulse_total_Ns",
    "min_tension_N",
    "min_tension_length_m",
    "min_tension_below_3km_N",
    "mean_tension_below_3km_N",
    "max_tension_below_3km_N",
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
    # Python floats as arrays (as `simulate`): one program per structure, not per value
    params, scenario, cfg = float_leaves_as_arrays(params, scenario, cfg)
    status, ts, ys, steps = _solve_steps(params, scenario, cfg, modes)
    ts, ys = np.asarray(ts), np.asarray(ys)
    keep = np.isfinite(ts)
    ts, ys = ts[keep], ys[keep]
    T = _step_thrusts(params, scenario, modes, ts, ys)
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
    tmax = np.maximum(h["tension_shuttle"], h["tension_subsatellite"])
    if below.sum() >= 2:
        th = ts[below]
        mean_below = float(np.trapezoid(mean_end[below], th) / (th[-1] - th[0]))
    else:
        mean_below = math.nan
    if below.any():
        min_below, max_below = float(tmin[below].min()), float(tmax[below].max())
    else:
        min_below = max_below = math.nan
    y_end = ys[-1]
    imp = y_end[2 * s + 2 : 2 * s + 5]
    L_end = float(h["L"][-1])
    return {
        "retrieval_time_s": float(y_end[2 * s + 1]),
        "retrieval_angle_rad": float(ts[-1]),
        "orbits": float(ts[-1] / (2 * math.pi)),
        "final_length_m": L_end,
        "impulse_alpha_Ns": float(imp[0]),
        "impulse_gamma_Ns": float(imp[1]),
        "impulse_c_Ns": float(imp[2]),
        "impulse_total_Ns": float(imp.sum()),
        "min_tension_N": float(tmin.min()),
        "min_tension_length_m": float(h["L"][np.argmin(tmin)]),
        "min_tension_below_3km_N": min_below,
        "mean_tension_below_3km_N": mean_below,
        "max_tension_below_3km_N": max_below,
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


# ---- batches: the running monitors of `simulate_assumed_modes_batch` -------------------

# folded at every accepted step's end, in this order; the last three carry the previous
# step end for the trapezoid of the mean tension below 3 km
AM_MONITOR_NAMES = (
    "min_tension",  # min over both ends [N]
    "min_tension_length",  # L at that minimum [m]
    "min_tension_below_3km",
    "max_tension_below_3km",
    "max_abs_alpha_minus_pi",
    "max_abs_gamma",
    "mean_tension_integral_below_3km",  # int (T_0 + T_1) / 2 dtheta [N rad]
    "theta_span_below_3km",  # [rad]
    "last_theta",
    "last_mean_tension",
    "last_below",  # 1.0 where the previous step end was below 3 km
)
_M = {k: i for i, k in enumerate(AM_MONITOR_NAMES)}


def _initial_monitors(dtype=jnp.float64):
    """Before the first step end: no sample (`NONE` sentinels), empty trapezoid."""
    m = jnp.zeros(len(AM_MONITOR_NAMES), dtype)
    m = m.at[_M["min_tension"]].set(NONE).at[_M["min_tension_below_3km"]].set(NONE)
    return m.at[_M["max_tension_below_3km"]].set(-NONE)


def _monitor_update(modes: am.ModeCounts, floor_region: float = FLOOR_REGION_M):
    """(sys, monitors, theta, state) -> monitors: the fold of one step end (the
    "below 3 km" entries below `floor_region` [m])."""
    _, _, eta_i, _, _ = ams._slices(modes)

    def update(sys: System, m, theta, y):
        q = y[: modes.size]
        e0, e1 = ams.end_strains(q, modes)
        t0, t1 = sys.params.EA * e0, sys.params.EA * e1
        tmin, tmax, tmean = jnp.minimum(t0, t1), jnp.maximum(t0, t1), 0.5 * (t0 + t1)
        L = length(sys.params, y[eta_i])
        below = L < floor_region
        segment = below & (m[_M["last_below"]] > 0.5)  # both ends of the interval below
        dtheta = theta - m[_M["last_theta"]]
        trap = 0.5 * (m[_M["last_mean_tension"]] + tmean) * dtheta
        new = {
            "min_tension": jnp.minimum(m[_M["min_tension"]], tmin),
            "min_tension_length": jnp.where(
                tmin < m[_M["min_tension"]], L, m[_M["min_tension_length"]]
            ),
            "min_tension_below_3km": jnp.where(
                below,
                jnp.minimum(m[_M["min_tension_below_3km"]], tmin),
                m[_M["min_tension_below_3km"]],
            ),
            "max_tension_below_3km": jnp.where(
                below,
                jnp.maximum(m[_M["max_tension_below_3km"]], tmax),
                m[_M["max_tension_below_3km"]],
            ),
            "max_abs_alpha_minus_pi": jnp.maximum(
                m[_M["max_abs_alpha_minus_pi"]], jnp.abs(q[0] - jnp.pi)
            ),
            "max_abs_gamma": jnp.maximum(m[_M["max_abs_gamma"]], jnp.abs(q[1])),
            "mean_tension_integral_below_3km": m[_M["mean_tension_integral_below_3km"]]
            + jnp.where(segment, trap, 0.0),
            "theta_span_below_3km": m[_M["theta_span_below_3km"]] + jnp.where(segment, dtheta, 0.0),
            "last_theta": theta,
            "last_mean_tension": tmean,
            "last_below": below.astype(m.dtype),
        }
        return jnp.stack([jnp.asarray(new[k], m.dtype) for k in AM_MONITOR_NAMES])

    return update


def _solve_summary(params, scenario, cfg, modes: am.ModeCounts):
    """One assumed-modes retrieval to its summary, O(1) memory: pure, `vmap`-safe.

    Returns:
        (status, summary {ASSUMED_MODES_SUMMARY_NAMES: scalar}, stats {STEP_COLUMNS}).
    """
    sys = _system(params, scenario)
    sol, status = _retrieval(
        params, scenario, cfg, modes, diffrax.SaveAt(t1=True), _initial_monitors()
    )
    theta_end, Y = sol.ts[-1], sol.ys[-1]
    n = ams.state_size(modes)
    y = Y[:n]
    # the end point: an event's state is interpolated inside the last step (whose
    # monitors are those of the step before), a plain end is the last step end (folding
    # it again changes nothing)
    m = _monitor_update(modes)(sys, Y[n:], theta_end, y)
    s = modes.size
    imp = y[2 * s + 2 : 2 * s + 5]
    L_end = length(params, y[2 * s])
    nan = jnp.asarray(jnp.nan, y.dtype)

    def sampled(v):
        return jnp.where(jnp.abs(v) < NONE, v, nan)

    span = m[_M["theta_span_below_3km"]]
    summary = {
        "retrieval_time_s": y[2 * s + 1],
        "retrieval_angle_rad": theta_end,
        "orbits": theta_end / (2 * jnp.pi),
        "final_length_m": L_end,
        "impulse_alpha_Ns": imp[0],
        "impulse_gamma_Ns": imp[1],
        "impulse_c_Ns": imp[2],
        "impulse_total_Ns": jnp.sum(imp),
        "min_tension_N": m[_M["min_tension"]],
        "min_tension_length_m": m[_M["min_tension_length"]],
        "min_tension_below_3km_N": sampled(m[_M["min_tension_below_3km"]]),
        "mean_tension_below_3km_N": jnp.where(
            span > 0, m[_M["mean_tension_integral_below_3km"]] / jnp.where(span > 0, span, 1.0), nan
        ),
        "max_tension_below_3km_N": sampled(m[_M["max_tension_below_3km"]]),
        "slack_length_m": jnp.where(status == Status.SLACK, L_end, nan),
        "max_abs_alpha_minus_pi_rad": m[_M["max_abs_alpha_minus_pi"]],
        "max_abs_gamma_rad": m[_M["max_abs_gamma"]],
        "final_abs_alpha_minus_pi_rad": jnp.abs(y[0] - jnp.pi),
        "final_abs_gamma_rad": jnp.abs(y[1]),
    }
    stats = {k: sol.stats[k] for k in ("num_steps", "num_accepted_steps", "num_rejected_steps")}
    return status, summary, stats


class AssumedModesBatch(eqx.Module):
    """A batch of assumed-modes retrievals (`simulate_assumed_modes_batch`).

    Attributes:
        modes: the `ModeCounts`.
        status: (batch,) `Status` codes.
        summary: {`ASSUMED_MODES_SUMMARY_NAMES`: (batch,) floats (SI)}.
        stats: {num_steps, num_accepted_steps, num_rejected_steps: (batch,) ints}.
    """

    modes: am.ModeCounts = eqx.field(static=True)
    status: jax.Array
    summary: dict
    stats: dict


_AM_BATCHED: dict = {}


def _am_batched(p_axis, s_axis):
    key = (p_axis, s_axis)
    if key not in _AM_BATCHED:
        _AM_BATCHED[key] = exported_jit(
            eqx.filter_vmap(_solve_summary, in_axes=(p_axis, s_axis, None, None)),
            name=f"assumed_modes_batch_{p_axis}_{s_axis}",
        )
    return _AM_BATCHED[key]


def simulate_assumed_modes_batch(
    params: Params,
    scenario: Scenario,
    modes: am.ModeCounts,
    *,
    batch_params: bool = True,
    batch_scenario: bool = False,
    config: SolverConfig | None = None,
) -> AssumedModesBatch:
    """`simulate_assumed_modes` under `jax.vmap`, summaries only (the sweeps' runner).

    Every array leaf of the batched input(s) carries a leading batch axis (build them
    with `tether_jax.stack`).  Each member gets its own status.  The summary is
    `simulate_assumed_modes`' (extrema and the mean below 3 km over the accepted steps'
    ends), computed by running monitors instead of saved steps.

    Args:
        params: physical parameters (SI), batched when `batch_params`.
        scenario: a `Scenario`, batched when `batch_scenario`.
        modes: the `assumed_modes.ModeCounts` (static).
        batch_params: `params` carries the batch axis.
        batch_scenario: `scenario` carries the batch axis.
        config: the `SolverConfig` (solver, tolerances, max_steps, t1_factor).

    Returns:
        The `AssumedModesBatch`.

    Raises:
        TypeError: params, scenario or config of the wrong type.
        ValueError: modes not a `ModeCounts`, nothing batched or batch sizes that
            differ, or what the assumed-modes retrieval does not model
            (`assumed_modes_system.check_supported`).
    """
    if not isinstance(modes, am.ModeCounts):
        raise ValueError(f"modes must be an assumed_modes.ModeCounts, got {modes!r}")
    _check_types(params, scenario)
    cfg = _config(config, {})
    check_batch(
        params,
        scenario,
        batch_params,
        batch_scenario,
        "simulate_assumed_modes_batch",
        "simulate_assumed_modes",
    )
    ams.check_supported(_system(params, scenario))
    params, scenario, cfg = float_leaves_as_arrays(params, scenario, cfg)
    fn = _am_batched(0 if batch_params else None, 0 if batch_scenario else None)
    status, summary, stats = fn(params, scenario, cfg, modes)
    return AssumedModesBatch(modes=modes, status=status, summary=summary, stats=stats)
