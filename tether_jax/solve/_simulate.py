"""Integrate a retrieval with diffrax: the pure solve, the single run in segments (with
progress between them), batches, status codes, histories and summaries.

`solve` is one compiled program per configuration (what `simulate_batch` vmaps);
`simulate` takes the same steps in segments of `SolverConfig.segment_steps` from the host
(`_run_phase`), continuing each exactly where the last stopped, so that it can report its
progress without a host callback in the compiled program (which JAX would not cache).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import (
    ETA,
    IMPULSE,
    MODELS,
    N_STATE,
    QD,
    TIME,
    Params,
    Scenario,
    System,
    initial_state,
    is_concrete,
    model_for,
    outputs,
    outputs_and_q,
    params_valid,
    validate_tree,
    vector_field,
)
from ..progress import RetrievalProgress
from ._diffrax_compat import resolve_root_finder_tols
from ._events import retrieval_events
from ._exported import exported_jit
from ._monitor import (
    FLOOR_REGION_M,
    MONITOR_NAMES,
    N_MONITOR,
    NONE,
    MonitoredSolver,
    RecordingController,
    monitor_values,
    state_norm,
)
from ._schema import _MODES, _OUTPUT_ROWS, HISTORY_NAMES
from ._solvers import LoopedDopri8, as_solver
from ._status import Status


class SolverConfig(eqx.Module):
    """Integrator choice.  Defaults chosen from benchmarks/solvers.py (see docs/performance.md).

    Attributes:
        solver: an adaptive diffrax solver, or one of the names in `SOLVERS` (converted by
            `as_solver`).
        rtol: the PID step-size controller's relative tolerance (> 0).
        atol: its absolute tolerance (> 0).
        max_steps: the step budget (static, >= 1); a run that exhausts it ends with
            `Status.SOLVER_FAILURE`.
        n_save: the points of the saved uniform theta grid of `Result.history` (static,
            >= 2).
        t1_factor: integrate to t1 = t1_factor times the schedule's nominal retrieval angle
            (> 0).
        progress: show the progress of a single `simulate` (a bar on a terminal, a few
            plain lines otherwise); host-side only, it does not change the compiled
            program.
        segment_steps: a single `simulate` integrates in segments of this many steps
            (static, >= 1), each continued exactly where the last one stopped (the same
            steps, bit for bit, as one solve), so that it can report its progress between
            them; `max_steps` then counts whole segments (rounded up).  `simulate_batch`
            runs one segment.

    Raises:
        ValueError: at construction, an unknown solver name, a concrete tolerance or
            t1_factor <= 0, or a step count or n_save that is not an integer >= its
            minimum.
    """

    solver: Any = eqx.field(default_factory=LoopedDopri8, converter=lambda s: as_solver(s))
    rtol: float = 1e-6
    atol: float = 1e-8
    max_steps: int = eqx.field(static=True, default=400_000)
    n_save: int = eqx.field(static=True, default=2001)
    t1_factor: float = 1.3  # integrate to t1 = factor * nominal retrieval angle
    progress: bool = eqx.field(static=True, default=False)
    segment_steps: int = eqx.field(static=True, default=4096)

    def __check_init__(self):
        for name in ("rtol", "atol", "t1_factor"):
            v = getattr(self, name)
            if is_concrete(v) and not np.all(np.asarray(v, float) > 0):
                raise ValueError(f"SolverConfig.{name} must be > 0, got {v!r}")
        for name, low in (("max_steps", 1), ("n_save", 2), ("segment_steps", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
                raise ValueError(f"SolverConfig.{name} must be an integer >= {low}, got {v!r}")


class Result(eqx.Module):
    """Outcome of one retrieval (or a batch, with a leading axis on every leaf).

    Attributes:
        status: a `Status` code (int32).
        summary: scalars (SI), named and with the units of `SUMMARY_UNITS`
            (handover_length_m only in the two-phase quasi-static model).
        history: arrays on a uniform theta grid of `SolverConfig.n_save` points (rows
            after the end are NaN): theta [rad], t [s], L [m], alpha_minus_pi, gamma
            [rad], A1..C2 [-], T_alpha, T_gamma, T_c [N], tension_shuttle,
            tension_subsatellite [N] and tension_swing_shuttle, tension_swing_subsatellite
            [N] (the amplitude of the fast longitudinal oscillation about them in the
            quasi-static model; 0 in the full model, whose tensions include it).
        final_state: the state y at the end (without the monitors).
        stats: the solver's num_steps, num_accepted_steps and num_rejected_steps.
    """

    status: jax.Array
    summary: dict
    history: dict
    final_state: jax.Array
    stats: dict


def _history(sys: System, ts, ys):
    def one(theta, y):
        o, q = outputs_and_q(sys, theta, y)
        h = {"theta": theta, "t": y[TIME], "alpha_minus_pi": q[0] - jnp.pi, "gamma": q[1]}
        h.update({n: q[2 + i] for i, n in enumerate(_MODES)})
        h.update({n: o[n] for n in _OUTPUT_ROWS})
        return {k: h[k] for k in HISTORY_NAMES}

    valid = jnp.isfinite(ts)
    ys_safe = jnp.where(valid[:, None], ys, ys[0])
    ts_safe = jnp.where(valid, ts, 0.0)
    h = jax.vmap(one)(ts_safe, ys_safe)
    return {k: jnp.where(valid, v, jnp.nan) for k, v in h.items()}


def inputs_valid(params: Params, scenario: Scenario):
    """Whether the inputs can be integrated (jit-safe).

    The compiled solve reports INVALID_INPUT otherwise, without integrating (values built
    with `eqx.tree_at` skip the checks of the constructors).

    Args:
        params: the physical parameters.
        scenario: the scenario.

    Returns:
        A boolean scalar: every floating leaf of params and scenario finite, the
        parameters physical (`params_valid`), and a finite, positive nominal retrieval
        angle.
    """
    leaves = [x for x in jax.tree.leaves((params, scenario)) if eqx.is_inexact_array(x)]
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
    theta = scenario.schedule.nominal_theta(params)
    return finite & params_valid(params) & jnp.isfinite(theta) & (theta > 0)


def _plan(params: Params, scenario: Scenario, cfg: SolverConfig):
    """(sys, y0, t1, ts, valid) of one retrieval; invalid inputs get t1 = 0 and a zero
    initial state, so the solve ends at once."""
    sys = System(params, scenario.control, scenario.schedule, scenario.options)
    valid = inputs_valid(params, scenario)
    y0 = initial_state(scenario.q0, scenario.qd0)
    y0 = jnp.where(valid, y0, initial_state(jnp.zeros(8).at[0].set(jnp.pi)))
    t1 = cfg.t1_factor * scenario.schedule.nominal_theta(params)
    t1 = jnp.where(valid, t1, 0.0)
    ts = jnp.linspace(0.0, t1, cfg.n_save)
    return sys, y0, t1, ts, valid


_DT0 = 1e-3  # first step [rad]


class Carry(eqx.Module):
    """Where an integration phase stands: everything needed to continue it exactly.

    Attributes:
        t: theta reached [rad].
        y: the state there (with the monitors).
        dt: the next step size [rad].
        controller_state: the step-size controller's state.
        solver_state: the solver's own state (e.g. the FSAL stage).
        made_jump: diffrax's flag of a discontinuity at `t`.
        num_steps: the steps so far.
        num_accepted_steps: the accepted steps so far.
        num_rejected_steps: the rejected steps so far.
    """

    t: jax.Array
    y: jax.Array
    dt: jax.Array
    controller_state: Any
    solver_state: Any
    made_jump: jax.Array
    num_steps: jax.Array
    num_accepted_steps: jax.Array
    num_rejected_steps: jax.Array


def _term():
    return diffrax.ODETerm(_augmented_field)


def _solver(cfg: SolverConfig):
    return MonitoredSolver(resolve_root_finder_tols(cfg.solver, cfg.rtol, cfg.atol, state_norm))


def _controller(cfg: SolverConfig):
    pid = diffrax.PIDController(rtol=cfg.rtol, atol=cfg.atol, norm=state_norm)
    return RecordingController(pid).wrap(1)


def _start(sys: System, y0, t0, t1, cfg: SolverConfig) -> Carry:
    """The carry of a phase that starts at (t0, y0) with the first step `_DT0`."""
    term, solver = _term(), _solver(cfg)
    t0 = jnp.asarray(t0, y0.dtype)
    tnext, cstate = _controller(cfg).init(
        term, t0, t1, y0, _DT0, sys, solver.func, solver.error_order(term)
    )
    tnext = jnp.minimum(tnext, t1)
    zero = jnp.zeros((), jnp.int32)
    return Carry(
        t=t0,
        y=y0,
        dt=cstate[1],
        # as arrays: the controller's init holds a Python bool where a finished segment
        # holds a traced one, and `simulate` compiled its segment program twice
        controller_state=jax.tree.map(jnp.asarray, cstate[0]),
        solver_state=solver.init(term, t0, tnext, y0, sys),
        made_jump=jnp.asarray(False),
        num_steps=zero,
        num_accepted_steps=zero,
        num_rejected_steps=zero,
    )


def _integrate(sys: System, carry: Carry, t1, ts, cfg: SolverConfig, event, max_steps: int):
    """Continue a phase from `carry` for at most `max_steps` steps (or to an event, or
    t1).  Returns (solution, carry at its end); the grid `ts` is clipped to the interval
    this call covers (rows before its start repeat its initial state)."""
    sol = diffrax.diffeqsolve(
        _term(),
        _solver(cfg),
        t0=carry.t,
        t1=t1,
        dt0=carry.dt,
        y0=carry.y,
        args=sys,
        saveat=diffrax.SaveAt(
            subs=[diffrax.SubSaveAt(ts=jnp.clip(ts, carry.t, t1)), diffrax.SubSaveAt(t1=True)],
            controller_state=True,
            solver_state=True,
            made_jump=True,
        ),
        stepsize_controller=_controller(cfg),
        event=event,
        max_steps=max_steps,
        throw=False,
        controller_state=(carry.controller_state, carry.dt),
        solver_state=carry.solver_state,
        made_jump=carry.made_jump,
    )
    (_, ts_end), (_, ys_end) = sol.ts, sol.ys
    st = sol.stats
    nxt = Carry(
        t=ts_end[-1],
        y=ys_end[-1],
        dt=sol.controller_state[1],
        controller_state=sol.controller_state[0],
        solver_state=sol.solver_state,
        made_jump=jnp.asarray(sol.made_jump),
        num_steps=carry.num_steps + st["num_steps"],
        num_accepted_steps=carry.num_accepted_steps + st["num_accepted_steps"],
        num_rejected_steps=carry.num_rejected_steps + st["num_rejected_steps"],
    )
    return sol, nxt


class Segment(eqx.Module):
    """What one call of `_integrate` produced, reduced to what the caller needs.

    Attributes:
        carry: the `Carry` at its end.
        ts: the grid rows this call saved (inf: not reached).
        ys: the states at those rows.
        event_mask: one boolean per event of the phase (reached, slack, and the
            hand-over in a two-phase first phase).
        result: the `diffrax.RESULTS` of the call.
    """

    carry: Carry
    ts: jax.Array  # the grid rows this call saved (inf: not reached)
    ys: jax.Array
    event_mask: tuple
    result: Any  # diffrax.RESULTS

    @property
    def out_of_steps(self):
        """The call stopped at its step budget (and may be continued)."""
        return self.result == diffrax.RESULTS.max_steps_reached


def _segment(
    sys: System, carry: Carry, t1, ts, cfg: SolverConfig, event, n_events: int, max_steps: int
) -> Segment:
    sol, nxt = _integrate(sys, carry, t1, ts, cfg, event, max_steps)
    (ts_grid, _), (ys_grid, _) = sol.ts, sol.ys
    # rows before this call's start repeat its initial state: they belong to an earlier one
    ts_grid = jnp.where(ts >= carry.t, ts_grid, jnp.inf)
    mask = sol.event_mask if sol.event_mask is not None else (False,) * n_events
    mask = tuple(jnp.asarray(m) for m in mask)
    return Segment(carry=nxt, ts=ts_grid, ys=ys_grid, event_mask=mask, result=sol.result)


def _status(segment: Segment):
    """Status code at the end of a phase (the hand-over event is not an ending).

    An event whose Newton root find did not converge still ends the run with that event:
    the crossing was detected by a sign change over the last step, and Newton's iterates
    are clipped to that step, so the end state lies inside it (seen when the tension
    goes slack while it oscillates with the C2 mode near 250 m: Newton can cycle on the
    oscillating condition, in a batch and not alone, depending on the step sequence)."""
    ev_reached, ev_slack = segment.event_mask[0], segment.event_mask[1]
    result = segment.result
    ok = diffrax.is_okay(result) | (_root_failed(result) & (ev_reached | ev_slack))
    return jnp.where(
        ~ok,
        Status.SOLVER_FAILURE,
        jnp.where(
            ev_slack,
            Status.SLACK,
            jnp.where(ev_reached, Status.REACHED_FINAL_LENGTH, Status.INCOMPLETE),
        ),
    )


def _root_failed(result):
    """The event's root find (Newton, clipped to the last step) did not converge."""
    return (result == diffrax.RESULTS.nonlinear_max_steps_reached) | (
        result == diffrax.RESULTS.nonlinear_divergence
    )


def _final_status(status, y_end, valid):
    finite = jnp.all(jnp.isfinite(y_end))
    status = jnp.where(finite, status, Status.SOLVER_FAILURE)
    return jnp.where(valid, status, Status.INVALID_INPUT).astype(jnp.int32)


def _stats(carry: Carry):
    return {
        "num_steps": carry.num_steps,
        "num_accepted_steps": carry.num_accepted_steps,
        "num_rejected_steps": carry.num_rejected_steps,
    }


def _augmented_field(theta, y, sys):
    dy = vector_field(theta, y[:N_STATE], sys)
    return jnp.concatenate([dy, jnp.zeros((N_MONITOR,), dy.dtype)])


def _phase_events(sys: System, phase: str, model_name: str):
    """(events, count) of a phase: "full" (a one-phase retrieval), "first" (the full-model
    first phase of a two-phase one, with the hand-over) or "second"; the event times are
    root-found with the tolerance of the scenario's model `model_name`."""
    model = MODELS[model_name]
    if phase == "first":
        handover = (model, sys.options.quasi_static_ratio)
        return retrieval_events(sys.params.eta_final, model.event_root_tol, handover), 3
    return retrieval_events(sys.params.eta_final, model.event_root_tol), 2


def _with_monitors(sys: System, y0):
    return jnp.concatenate([y0, monitor_values(sys, 0.0, y0)])


def _finish(sys: System, ts, ys_grid, seg: Segment, valid):
    """(status, summary, history, final_state, stats) of a full-model retrieval."""
    y_end, theta_end = seg.carry.y, seg.carry.t
    status = _final_status(_status(seg), y_end, valid)
    hist = _history(sys, ts, ys_grid[:, :N_STATE])
    summary = _summary(sys, theta_end, y_end, status, hist)
    return status, summary, hist, y_end[:N_STATE], _stats(seg.carry)


def solve(params: Params, scenario: Scenario, cfg: SolverConfig):
    """The pure solve of one retrieval, without checks or progress.

    jit/vmap/grad-safe, one compiled program; what `simulate_batch` vmaps, and `simulate`
    takes the same steps in segments.  Invalid inputs (NaN, non-physical values) give
    `Status.INVALID_INPUT` without integrating.

    Args:
        params: as in `simulate` (array leaves; Python floats are static under
            `eqx.filter_jit`, so pass arrays to avoid a recompile per value).
        scenario: as in `simulate` (likewise).
        cfg: a `SolverConfig` (its `progress` is ignored).

    Returns:
        (status, summary, history, final_state, stats), the fields of a `Result`.
    """
    if model_for(scenario.options).two_phase:
        return _solve_two_phase(params, scenario, cfg)
    sys, y0, t1, ts, valid = _plan(params, scenario, cfg)
    carry = _start(sys, _with_monitors(sys, y0), 0.0, t1, cfg)
    event, n = _phase_events(sys, "full", sys.options.longitudinal)
    seg = _segment(sys, carry, t1, ts, cfg, event, n, cfg.max_steps)
    return _finish(sys, seg.ts, seg.ys, seg, valid)


def _full_model(sys: System) -> System:
    full = dataclasses.replace(sys.options, longitudinal="full")
    return System(sys.params, sys.control, sys.schedule, full)


def _two_phase_start(params: Params, scenario: Scenario, cfg: SolverConfig):
    """(sys, full, ts, t1, valid, start_reduced, t1_first, carry of the first phase)."""
    sys, y0, t1, ts, valid = _plan(params, scenario, cfg)
    full = _full_model(sys)
    model = model_for(sys.options)
    start_reduced = model.handover_measure(full, 0.0, y0) >= sys.options.quasi_static_ratio
    t1_first = jnp.where(start_reduced, 0.0, t1)
    carry = _start(full, _with_monitors(full, y0), 0.0, t1_first, cfg)
    return sys, full, ts, t1, valid, start_reduced, t1_first, carry


def _handover(sys: System, seg1: Segment, start_reduced, t1):
    """(switched, carry of the second phase's start state, its t1)."""
    mask1 = seg1.event_mask
    handed_over = diffrax.is_okay(seg1.result) | _root_failed(seg1.result)  # see _status
    switched = start_reduced | (handed_over & mask1[2] & ~mask1[0] & ~mask1[1])
    theta_s, y_s = seg1.carry.t, seg1.carry.y
    reduced = model_for(sys.options).initial_state(sys, y_s[:N_STATE], theta_s)
    y_red = jnp.concatenate([reduced, y_s[N_STATE:]])
    y2 = jnp.where(switched, y_red, y_s)
    t1_second = jnp.where(switched, t1, theta_s)
    return switched, y2, theta_s, t1_second


def _finish_two_phase(sys: System, full: System, ts, seg1: Segment, seg2: Segment, switched, valid):
    """Outputs of the two-phase quasi-static retrieval: first-phase rows before the
    hand-over, second-phase rows after it."""
    theta_s = seg1.carry.t
    first_rows = ts < theta_s
    second_rows = switched & ~first_rows & jnp.isfinite(seg2.ts)
    h1 = _history(full, jnp.where(first_rows, seg1.ts, jnp.inf), seg1.ys[:, :N_STATE])
    h2 = _history(sys, jnp.where(second_rows, seg2.ts, jnp.inf), seg2.ys[:, :N_STATE])
    hist = {k: jnp.where(first_rows, h1[k], h2[k]) for k in h1}
    status1 = _status(seg1)
    status = jnp.where(switched, _status(seg2), status1)
    y_end = jnp.where(switched, seg2.carry.y, seg1.carry.y)
    theta_end = jnp.where(switched, seg2.carry.t, theta_s)
    status = _final_status(status, y_end, valid)
    s_red = _summary(sys, theta_end, y_end, status, hist)
    s_full = _summary(full, theta_end, y_end, status, hist)
    summary = {k: jnp.where(switched, s_red[k], s_full[k]) for k in s_red}
    summary["handover_length_m"] = jnp.where(
        switched, sys.params.L_initial * jnp.exp(seg1.carry.y[ETA]), jnp.nan
    )
    st1, st2 = _stats(seg1.carry), _stats(seg2.carry)
    stats = {k: st1[k] + st2[k] for k in st1}
    return status, summary, hist, y_end[:N_STATE], stats


def _solve_two_phase(params: Params, scenario: Scenario, cfg: SolverConfig):
    """Quasi-static model: the full model while the fast mode is not yet well separated
    (omega_fast / omega_slow < `ModelOptions.quasi_static_ratio`), then the reduced
    model from the hand-over state (`AbstractLongitudinalModel.initial_state`) to the end.
    Both phases always run (a zero-length second phase when the first one ends the
    retrieval), so the program is the same for every member of a batch."""
    sys, full, ts, t1, valid, start_reduced, t1_first, carry1 = _two_phase_start(
        params, scenario, cfg
    )
    ev1, n1 = _phase_events(full, "first", sys.options.longitudinal)
    seg1 = _segment(full, carry1, t1_first, ts, cfg, ev1, n1, cfg.max_steps)
    switched, y2, theta_s, t1_second = _handover(sys, seg1, start_reduced, t1)
    carry2 = _start(sys, y2, theta_s, t1_second, cfg)
    ev2, n2 = _phase_events(sys, "second", sys.options.longitudinal)
    seg2 = _segment(sys, carry2, t1_second, ts, cfg, ev2, n2, cfg.max_steps)
    return _finish_two_phase(sys, full, ts, seg1, seg2, switched, valid)


def _summary(sys: System, theta_end, y_end, status, hist):
    m = dict(zip(MONITOR_NAMES, y_end[N_STATE:], strict=True))
    impulse = y_end[IMPULSE]
    o = outputs(sys, theta_end, y_end[:N_STATE])
    slack = status == Status.SLACK
    below = hist["L"] < FLOOR_REGION_M  # NaN rows (after the end) compare False
    mean_T = 0.5 * (hist["tension_shuttle"] + hist["tension_subsatellite"])
    return {
        "mean_tension_below_3km_N": jnp.sum(jnp.where(below, mean_T, 0.0)) / jnp.sum(below),
        "retrieval_time_s": y_end[TIME],
        "retrieval_angle_rad": theta_end,
        "orbits": theta_end / (2 * jnp.pi),
        "final_length_m": o["L"],
        "impulse_alpha_Ns": impulse[0],
        "impulse_gamma_Ns": impulse[1],
        "impulse_c_Ns": impulse[2],
        "impulse_total_Ns": jnp.sum(impulse),
        "min_tension_N": m["min_tension"],
        "min_tension_length_m": m["min_tension_length"],
        "min_tension_below_3km_N": jnp.where(
            m["min_tension_below_3km"] < 0.1 * NONE, m["min_tension_below_3km"], jnp.nan
        ),
        "max_tension_below_3km_N": jnp.where(
            m["max_tension_below_3km"] > -0.1 * NONE, m["max_tension_below_3km"], jnp.nan
        ),
        "slack_length_m": jnp.where(slack, o["L"], jnp.nan),
        "max_abs_alpha_minus_pi_rad": m["max_abs_alpha_minus_pi"],
        "max_abs_gamma_rad": m["max_abs_gamma"],
        "max_A_amplitude": m["max_A_amplitude"],
        "max_B_amplitude": m["max_B_amplitude"],
        "final_abs_alpha_minus_pi_rad": jnp.abs(y_end[0] - jnp.pi),
        "final_abs_gamma_rad": jnp.abs(y_end[1]),
        "final_rate_norm": jnp.sqrt(jnp.sum(y_end[QD] ** 2)),
    }


@exported_jit
def _plan_full(params: Params, scenario: Scenario, cfg: SolverConfig):
    sys, y0, t1, ts, valid = _plan(params, scenario, cfg)
    return sys, _start(sys, _with_monitors(sys, y0), 0.0, t1, cfg), t1, ts, valid


@exported_jit
def _run_segment(sys: System, carry: Carry, t1, ts, cfg: SolverConfig, phase: str, model: str):
    event, n = _phase_events(sys, phase, model)
    return _segment(sys, carry, t1, ts, cfg, event, n, min(cfg.segment_steps, cfg.max_steps))


_finish_jit = exported_jit(_finish)


_two_phase_start_jit = exported_jit(_two_phase_start)


_finish_two_phase_jit = exported_jit(_finish_two_phase)


@exported_jit
def _second_phase_start(sys: System, seg1: Segment, start_reduced, t1, cfg: SolverConfig):
    switched, y2, theta_s, t1_second = _handover(sys, seg1, start_reduced, t1)
    return switched, _start(sys, y2, theta_s, t1_second, cfg), t1_second


def _run_phase(
    sys: System, carry: Carry, t1, ts, cfg: SolverConfig, phase: str, model: str, report
) -> Segment:
    """A phase as consecutive segments of `cfg.segment_steps` steps, each continuing
    exactly where the last stopped, until an event, a failure, t1 or `cfg.max_steps`
    steps (rounded up to whole segments); `report(carry)` after each.  Returns the last
    segment with the grid rows of all of them."""
    ts_grid, ys_grid = None, None
    while True:
        seg = _run_segment(sys, carry, t1, ts, cfg, phase, model)
        seg_ts, seg_ys = np.asarray(seg.ts), np.asarray(seg.ys)
        if ts_grid is None:
            ts_grid, ys_grid = seg_ts.copy(), seg_ys.copy()
        else:
            rows = np.isfinite(seg_ts)
            ts_grid[rows], ys_grid[rows] = seg_ts[rows], seg_ys[rows]
        carry = seg.carry
        report(carry)
        if not bool(seg.out_of_steps) or int(carry.num_steps) >= cfg.max_steps:
            return dataclasses.replace(seg, ts=jnp.asarray(ts_grid), ys=jnp.asarray(ys_grid))


def _solve_in_segments(params: Params, scenario: Scenario, cfg: SolverConfig, report):
    """The steps of `solve`, taken by `_run_phase` from the host."""
    if not model_for(scenario.options).two_phase:
        sys, carry, t1, ts, valid = _plan_full(params, scenario, cfg)
        seg = _run_phase(sys, carry, t1, ts, cfg, "full", scenario.options.longitudinal, report)
        return _finish_jit(sys, seg.ts, seg.ys, seg, valid)
    sys, full, ts, t1, valid, start_reduced, t1_first, carry1 = _two_phase_start_jit(
        params, scenario, cfg
    )
    name = scenario.options.longitudinal
    seg1 = _run_phase(full, carry1, t1_first, ts, cfg, "first", name, report)
    switched, carry2, t1_second = _second_phase_start(sys, seg1, start_reduced, t1, cfg)
    seg2 = _run_phase(sys, carry2, t1_second, ts, cfg, "second", name, report)
    return _finish_two_phase_jit(sys, full, ts, seg1, seg2, switched, valid)


def simulate(
    params: Params, scenario: Scenario, *, config: SolverConfig | None = None, **overrides
) -> Result:
    """Simulate one retrieval.

    Args:
        params: physical parameters (SI), e.g. `tether_jax.paper_params()`.
        scenario: a `Scenario` (e.g. `tether_jax.get_scenario("fig2")`).
        config: a `SolverConfig` (default `SolverConfig()`).
        **overrides: `SolverConfig` fields (solver=, rtol=, atol=, max_steps=, n_save=,
            t1_factor=, progress=, segment_steps=) that replace those of `config`.

    Returns:
        `Result` with status, summary (SI scalars), history and solver statistics.
        The solve never raises inside jit: failures are reported in `status`.

    Raises:
        TypeError: params or scenario of the wrong type, or an unknown solver option.
        ValueError: an invalid value (naming the field), or batched inputs (use
            `simulate_batch`).
    """
    _check_types(params, scenario)
    cfg = _config(config, overrides)
    _check_unbatched(params, scenario)
    validate_tree((params, scenario))
    progress, cfg = cfg.progress, dataclasses.replace(cfg, progress=False)  # host-side only
    params, scenario, cfg = float_leaves_as_arrays(params, scenario, cfg)
    bar = RetrievalProgress(
        scenario.name, float(params.L_initial), float(params.L_final), enabled=progress
    )
    with bar:

        def report(carry: Carry):
            if progress:
                y = np.asarray(carry.y)
                bar.update(
                    float(params.L_initial) * math.exp(y[ETA]), float(y[TIME]), int(carry.num_steps)
                )

        status, summary, hist, y_end, stats = _solve_in_segments(params, scenario, cfg, report)
        bar.close(Status(int(status)).name.lower())
    return Result(status=status, summary=summary, history=hist, final_state=y_end, stats=stats)


def stack(trees):
    """Stack a sequence of equal-structure pytrees along a new leading axis.

    Args:
        trees: the pytrees (Params, Scenario, ...), variants of one object.

    Returns:
        One pytree whose array leaves have a leading batch axis (jnp arrays).

    Raises:
        ValueError: an empty sequence, or trees of different structure.
    """
    trees = list(trees)
    if not trees:
        raise ValueError("stack needs at least one tree, got an empty sequence")
    structures = {jax.tree.structure(t) for t in trees}
    if len(structures) > 1:
        raise ValueError(
            "stack: the trees differ in structure (types, static fields or "
            "which fields are set); stack only variants of one object"
        )
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def simulate_batch(
    params: Params,
    scenario: Scenario,
    *,
    batch_params: bool = True,
    batch_scenario: bool = False,
    config: SolverConfig | None = None,
    **overrides,
) -> Result:
    """`simulate` under `jax.vmap`.

    Every array leaf of the batched pytree(s) carries a leading batch axis (build them
    with `stack`).  Each member gets its own status; a failing member never raises or
    spoils the others (adaptive steps run in lockstep, so a batch costs about N times the
    slowest member's steps: docs/performance.md, "Batches").  Runs one segment of
    `max_steps` and shows no progress.

    Args:
        params: physical parameters (SI), batched when `batch_params`.
        scenario: a `Scenario`, batched when `batch_scenario`.
        batch_params: `params` carries the batch axis.
        batch_scenario: `scenario` carries the batch axis.
        config: a `SolverConfig` (default `SolverConfig()`).
        **overrides: `SolverConfig` fields that replace those of `config`.

    Returns:
        A `Result` with a leading batch axis on every leaf.

    Raises:
        TypeError: as in `simulate`.
        ValueError: as in `simulate`; also when nothing is batched, a batched input has
            no batch axis (or leaves of different batch sizes), or the batch sizes of
            params and scenario differ.
    """
    _check_types(params, scenario)
    cfg = _config(config, overrides)
    check_batch(params, scenario, batch_params, batch_scenario, "simulate_batch", "simulate")
    cfg = dataclasses.replace(cfg, progress=False)
    params, scenario, cfg = float_leaves_as_arrays(params, scenario, cfg)
    p_axis = 0 if batch_params else None
    s_axis = 0 if batch_scenario else None
    fn = _batched(p_axis, s_axis)
    status, summary, hist, y_end, stats = fn(params, scenario, cfg)
    return Result(status=status, summary=summary, history=hist, final_state=y_end, stats=stats)


def _check_types(params, scenario):
    if not isinstance(params, Params):
        raise TypeError(f"params must be a tether_jax.Params, got {type(params).__name__}")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a tether_jax.Scenario, got {type(scenario).__name__}")


def _leading_shapes(tree):
    """{field path: shape} of the array leaves of params (or the float leaves of a
    scenario that are scalars in the presets)."""
    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        if eqx.is_array_like(leaf) and not isinstance(leaf, bool):
            out[jax.tree_util.keystr(path)] = np.shape(leaf)
    return out


def _check_unbatched(params: Params, scenario: Scenario):
    for path, shape in _leading_shapes(params).items():
        if shape != ():
            raise ValueError(
                f"params{path} has shape {shape}: these params are a batch "
                f"(of {shape[0]}); use simulate_batch for batches"
            )
    for name in ("q0", "qd0"):
        shape = np.shape(getattr(scenario, name))
        if shape != (8,):
            raise ValueError(
                f"scenario.{name} has shape {shape}, not (8,): this scenario "
                f"is a batch; use simulate_batch(..., batch_scenario=True)"
            )


def check_batch(params, scenario, batch_params, batch_scenario, who: str, single: str):
    """The checks of a batched entry point (`simulate_batch`, and the assumed-modes
    one): the batched inputs carry one common leading size, something is batched, and
    every value is valid (`validate_tree`); `ValueError` naming the problem."""
    sizes = {}
    for name, tree, batched in (
        ("params", params, batch_params),
        ("scenario", scenario, batch_scenario),
    ):
        if batched:
            sizes[name] = _batch_size(name, tree)
    if len(set(sizes.values())) > 1:
        raise ValueError(
            "batch sizes differ: " + ", ".join(f"{k} has {v} members" for k, v in sizes.items())
        )
    if not sizes:
        raise ValueError(
            f"{who}: batch params or scenario (or both); for one retrieval use {single}"
        )
    validate_tree((params, scenario))


def _batch_size(name: str, tree) -> int:
    """The common leading size of a batched tree's array leaves (`ValueError` if none or
    they disagree)."""
    if name == "params":
        shapes = _leading_shapes(tree)
    else:
        shapes = {f".{k}": np.shape(getattr(tree, k)) for k in ("q0", "qd0")}
        shapes = {k: v[:-1] for k, v in shapes.items()}  # (batch, 8) -> (batch,)
    sizes = {v[0] for v in shapes.values() if len(v) >= 1}
    if not sizes or any(len(v) == 0 for v in shapes.values()):
        unbatched = [k for k, v in shapes.items() if len(v) == 0]
        raise ValueError(
            f"{name} is not batched ({name}{unbatched[0] if unbatched else ''} "
            f"has no leading batch axis); build the batch with tether_jax.stack"
        )
    if len(sizes) > 1:
        raise ValueError(f"{name}: its leaves have different batch sizes {sorted(sizes)}")
    return sizes.pop()


def _batched(p_axis, s_axis):
    key = (p_axis, s_axis)
    if key not in _BATCHED:
        _BATCHED[key] = exported_jit(
            eqx.filter_vmap(solve, in_axes=(p_axis, s_axis, None)),
            name=f"solve_batch_{p_axis}_{s_axis}",
        )
    return _BATCHED[key]


_BATCHED: dict = {}


def float_leaves_as_arrays(*trees):
    """Python-float leaves -> float64 arrays.

    `eqx.filter_jit` treats Python floats as static, so without this every new parameter
    value, gain or tolerance recompiles.

    Args:
        *trees: pytrees.

    Returns:
        The tuple of the trees with every Python-float leaf a float64 array.
    """

    def conv(x):
        return jnp.asarray(x, dtype=jnp.float64) if isinstance(x, float) else x

    return jax.tree.map(conv, trees)


def _config(config, overrides) -> SolverConfig:
    cfg = SolverConfig() if config is None else config
    if not isinstance(cfg, SolverConfig):
        raise TypeError(f"config must be a tether_jax.SolverConfig, got {type(cfg).__name__}")
    if overrides:
        unknown = set(overrides) - set(SolverConfig.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown solver option(s): {', '.join(sorted(unknown))}")
        cfg = dataclasses.replace(cfg, **overrides)
    return cfg
