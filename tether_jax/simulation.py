"""Integrate a retrieval with diffrax: events, status codes, histories and summaries."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .dynamics import end_strains
from .fast_mode import frequency_ratio, reduce_initial_state
from .monitor import (
    FLOOR_REGION_M,
    MONITOR_NAMES,
    N_MONITOR,
    NONE,
    MonitoredSolver,
    monitor_values,
    resolve_root_finder_tols,
    state_norm,
)
from .params import Params, _is_concrete
from .scenarios import Scenario
from .system import (
    ETA,
    IMPULSE,
    N_STATE,
    QD,
    TIME,
    System,
    initial_state,
    outputs,
    outputs_and_q,
    physical_state,
    vector_field,
)


class Status(enum.IntEnum):
    """Per-trajectory outcome (an integer array inside jit; never raises)."""

    REACHED_FINAL_LENGTH = 0
    SLACK = 1
    SOLVER_FAILURE = 2  # max_steps reached, step size collapsed, non-finite state
    INCOMPLETE = 3  # t1 reached before either event


def slack_measure(sys: System, theta, y):
    """> 0 while taut; the slack event fires at its zero crossing.  In the quasi-static
    model the strains are the lower envelope of the fast-mode swing."""
    q, _, _, swing = physical_state(sys, theta, y)
    criterion = sys.options.slack_criterion
    if criterion == "linear":
        return jnp.minimum(q[6] - swing[0], q[6] + 3.0 * q[7] - swing[1])
    if criterion == "c1":
        return q[6] - swing[0]
    eps0, eps1 = end_strains(q)
    return jnp.minimum(eps0 - swing[0], eps1 - swing[1])


class SolverConfig(eqx.Module):
    """Integrator choice.  Defaults chosen from benchmarks/solvers.py (see docs/performance.md)."""

    solver: Any = diffrax.Dopri8()
    rtol: float = 1e-6
    atol: float = 1e-8
    max_steps: int = eqx.field(static=True, default=400_000)
    n_save: int = eqx.field(static=True, default=2001)
    t1_factor: float = 1.3  # integrate to t1 = factor * nominal retrieval angle
    progress: bool = eqx.field(static=True, default=False)  # tqdm bar over theta

    def __check_init__(self):
        for name in ("rtol", "atol"):
            v = getattr(self, name)
            if _is_concrete(v) and not np.all(np.asarray(v, float) > 0):
                raise ValueError(f"SolverConfig.{name} must be > 0, got {v!r}")
        if self.max_steps < 1:
            raise ValueError("SolverConfig.max_steps must be >= 1")
        if self.n_save < 2:
            raise ValueError("SolverConfig.n_save must be >= 2")


class Result(eqx.Module):
    """Outcome of one retrieval (or a batch, with a leading axis on every leaf).

    `history` holds arrays on a uniform theta grid (rows after the end are NaN):
    theta [rad], t [s], L [m], alpha_minus_pi, gamma [rad], A1..C2 [-],
    T_alpha, T_gamma, T_c [N], tension_shuttle, tension_subsatellite [N] and
    tension_swing_shuttle, tension_swing_subsatellite [N] (the amplitude of the fast
    longitudinal oscillation about them in the quasi-static model; 0 in the full model,
    whose tensions include it).
    `summary` holds scalars (SI); `status` a `Status` code; `final_state` y at the end.
    """

    status: jax.Array
    summary: dict
    history: dict
    final_state: jax.Array
    stats: dict


def _events(eta_final, switch_ratio=None, root_tol=(1e-10, 1e-12)):
    """Terminal events: final length reached, slack, and (first phase of the quasi-static
    model) the hand-over to the reduced model once omega_fast / omega_slow >= ratio."""

    def reached(t, y, args, **kw):
        return y[ETA] - eta_final

    def slack(t, y, args, **kw):
        return slack_measure(args, t, y[:N_STATE])

    conds = (reached, slack)
    if switch_ratio is not None:

        def switch(t, y, args, **kw):
            return frequency_ratio(args, t, y) - switch_ratio

        conds = conds + (switch,)
    rtol, atol = root_tol
    return diffrax.Event(cond_fn=conds, root_finder=optx.Newton(rtol=rtol, atol=atol))


_MODES = ("A1", "A2", "B1", "B2", "C1", "C2")
_OUTPUT_ROWS = ("L", "T_alpha", "T_gamma", "T_c", "tension_shuttle", "tension_subsatellite",
                "tension_swing_shuttle", "tension_swing_subsatellite")  # fmt: skip
# the rows of Result.history, in order (also sizes the sweep's memory estimate)
HISTORY_NAMES = ("theta", "t", "L", "alpha_minus_pi", "gamma", *_MODES, *_OUTPUT_ROWS[1:])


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


def _solve(params: Params, scenario: Scenario, cfg: SolverConfig):
    """Pure solve: (status, summary, history, final_state, stats).  vmap/grad-safe."""
    sys = System(params, scenario.control, scenario.schedule, scenario.options)
    y0 = initial_state(scenario.q0, scenario.qd0)
    t1 = cfg.t1_factor * scenario.schedule.nominal_theta(params)
    ts = jnp.linspace(0.0, t1, cfg.n_save)
    if scenario.options.longitudinal == "quasi_static":
        return _solve_two_phase(sys, y0, t1, ts, cfg)
    y0 = jnp.concatenate([y0, monitor_values(sys, 0.0, y0)])
    sol = _integrate(sys, y0, 0.0, t1, ts, cfg, _events(params.eta_final))
    status = _status(sol)
    (ts_grid, ts_end), (ys_grid, ys_end) = sol.ts, sol.ys
    y_end, theta_end = ys_end[-1], ts_end[-1]
    status = _finite_status(status, y_end)
    hist = _history(sys, ts_grid, ys_grid[:, :N_STATE])
    summary = _summary(sys, theta_end, y_end, status, hist)
    return status, summary, hist, y_end[:N_STATE], _stats(sol)


def _solve_two_phase(sys: System, y0, t1, ts, cfg: SolverConfig):
    """Quasi-static model: the full model while the fast mode is not yet well separated
    (omega_fast / omega_slow < `ModelOptions.quasi_static_ratio`), then the reduced
    model from the hand-over state (`fast_mode.reduce_initial_state`) to the end.
    Both phases always run (a zero-length second phase when the first one ends the
    retrieval), so the program is the same for every member of a batch."""
    opt = sys.options
    full = System(sys.params, sys.control, sys.schedule, _with(opt, longitudinal="full"))
    ratio = opt.quasi_static_ratio
    start_reduced = frequency_ratio(full, 0.0, y0) >= ratio
    t1_first = jnp.where(start_reduced, 0.0, t1)
    y0 = jnp.concatenate([y0, monitor_values(full, 0.0, y0)])
    ev1 = _events(sys.params.eta_final, ratio, root_tol=_QS_ROOT_TOL)
    sol1 = _integrate(full, y0, 0.0, t1_first, jnp.minimum(ts, t1_first), cfg, ev1)
    (ts1, ts1_end), (ys1, ys1_end) = sol1.ts, sol1.ys
    theta_s, y_s = ts1_end[-1], ys1_end[-1]
    mask1 = sol1.event_mask if sol1.event_mask is not None else (False, False, False)
    handed_over = diffrax.is_okay(sol1.result) | _root_failed(sol1.result)  # see _status
    switched = start_reduced | (handed_over & mask1[2] & ~mask1[0] & ~mask1[1])
    y_red = jnp.concatenate([reduce_initial_state(sys, y_s[:N_STATE], theta_s), y_s[N_STATE:]])
    y2 = jnp.where(switched, y_red, y_s)
    t1_second = jnp.where(switched, t1, theta_s)
    sol2 = _integrate(sys, y2, theta_s, t1_second, jnp.clip(ts, theta_s, t1_second), cfg,
                      _events(sys.params.eta_final, root_tol=_QS_ROOT_TOL))  # fmt: skip
    (ts2, ts2_end), (ys2, ys2_end) = sol2.ts, sol2.ys
    # history: first-phase rows before the hand-over, second-phase rows after it
    first_rows = ts < theta_s
    second_rows = switched & ~first_rows & jnp.isfinite(ts2)
    h1 = _history(full, jnp.where(first_rows, ts1, jnp.inf), ys1[:, :N_STATE])
    h2 = _history(sys, jnp.where(second_rows, ts2, jnp.inf), ys2[:, :N_STATE])
    hist = {k: jnp.where(first_rows, h1[k], h2[k]) for k in h1}
    status1 = _status(sol1, switch_event=True)
    status = jnp.where(switched, _status(sol2), status1)
    y_end = jnp.where(switched, ys2_end[-1], ys1_end[-1])
    theta_end = jnp.where(switched, ts2_end[-1], theta_s)
    status = _finite_status(status, y_end)
    s_red = _summary(sys, theta_end, y_end, status, hist)
    s_full = _summary(full, theta_end, y_end, status, hist)
    summary = {k: jnp.where(switched, s_red[k], s_full[k]) for k in s_red}
    summary["handover_length_m"] = jnp.where(
        switched, sys.params.L_initial * jnp.exp(y_s[ETA]), jnp.nan
    )
    st1, st2 = _stats(sol1), _stats(sol2)
    stats = {k: st1[k] + st2[k] for k in st1}
    return status, summary, hist, y_end[:N_STATE], stats


# Event-time tolerances [rad] of the quasi-static solve: the slaved solve in its slack
# measure is noisy at the 1e-12 level, where Newton on the event time can stall (seen on
# Fig. 3); 1e-8 rad is ~10 us of retrieval time.
_QS_ROOT_TOL = (1e-8, 1e-8)


def _with(options, **changes):
    return dataclasses.replace(options, **changes)


def _integrate(sys: System, y0, t0, t1, ts, cfg: SolverConfig, event):
    solver = MonitoredSolver(resolve_root_finder_tols(cfg.solver, cfg.rtol, cfg.atol))
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_augmented_field),
        solver,
        t0=t0,
        t1=t1,
        dt0=1e-3,
        y0=y0,
        args=sys,
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=cfg.rtol, atol=cfg.atol, norm=state_norm),
        event=event,
        max_steps=cfg.max_steps,
        throw=False,
        progress_meter=diffrax.TqdmProgressMeter() if cfg.progress else diffrax.NoProgressMeter(),
    )


def _status(sol, switch_event=False):
    """Status code of one diffrax solution (the hand-over event is not an ending).

    An event whose Newton root find did not converge still ends the run with that event:
    the crossing was detected by a sign change over the last step, and Newton's iterates
    are clipped to that step, so the end state lies inside it (seen when the tension
    goes slack while it oscillates with the C2 mode near 250 m: Newton can cycle on the
    oscillating condition, in a batch and not alone, depending on the step sequence)."""
    n = 3 if switch_event else 2
    mask = sol.event_mask if sol.event_mask is not None else (False,) * n
    ev_reached, ev_slack = mask[0], mask[1]
    ok = diffrax.is_okay(sol.result) | (_root_failed(sol.result) & (ev_reached | ev_slack))
    return jnp.where(
        ~ok,
        Status.SOLVER_FAILURE,
        jnp.where(ev_slack, Status.SLACK, jnp.where(ev_reached, Status.REACHED_FINAL_LENGTH,
                                                     Status.INCOMPLETE)),
    )  # fmt: skip


def _root_failed(result):
    """The event's root find (Newton, clipped to the last step) did not converge."""
    return (result == diffrax.RESULTS.nonlinear_max_steps_reached) | (
        result == diffrax.RESULTS.nonlinear_divergence
    )


def _finite_status(status, y_end):
    finite = jnp.all(jnp.isfinite(y_end))
    return jnp.where(finite, status, Status.SOLVER_FAILURE).astype(jnp.int32)


def _stats(sol):
    return {
        "num_steps": sol.stats["num_steps"],
        "num_accepted_steps": sol.stats["num_accepted_steps"],
        "num_rejected_steps": sol.stats["num_rejected_steps"],
    }


def _augmented_field(theta, y, sys):
    dy = vector_field(theta, y[:N_STATE], sys)
    return jnp.concatenate([dy, jnp.zeros((N_MONITOR,), dy.dtype)])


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


_solve_jit = eqx.filter_jit(_solve)


def simulate(params: Params, scenario: Scenario, *, config: SolverConfig | None = None,
             **overrides) -> Result:  # fmt: skip
    """Simulate one retrieval.

    Args:
        params: physical parameters (SI), e.g. `tether_jax.paper_params()`.
        scenario: a `Scenario` (e.g. `tether_jax.scenarios.fig2()`).
        config: a `SolverConfig`; keyword overrides (solver=, rtol=, atol=,
            max_steps=, n_save=) replace its fields.
    Returns:
        `Result` with status, summary (SI scalars), history and solver statistics.
        The solve never raises inside jit: failures are reported in `status`.
    """
    if not isinstance(params, Params):
        raise TypeError(f"params must be a tether_jax.Params, got {type(params).__name__}")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a tether_jax.Scenario, got {type(scenario).__name__}")
    cfg = _config(config, overrides)
    params, scenario, cfg = _float_leaves_as_arrays(params, scenario, cfg)
    status, summary, hist, y_end, stats = _solve_jit(params, scenario, cfg)
    return Result(status=status, summary=summary, history=hist, final_state=y_end, stats=stats)


def stack(trees):
    """Stack a list of equal-structure pytrees (Params, Scenario, ...) along a new axis 0."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def simulate_batch(params: Params, scenario: Scenario, *, batch_params: bool = True,
                   batch_scenario: bool = False, config: SolverConfig | None = None,
                   **overrides) -> Result:  # fmt: skip
    """`simulate` under `jax.vmap`: every array leaf of the batched pytree(s) carries a
    leading batch axis (build them with `stack`).  Each member gets its own status;
    a failing member never raises or spoils the others (adaptive steps run in lockstep,
    so the batch costs about N x the slowest member)."""
    cfg = _config(config, overrides)
    params, scenario, cfg = _float_leaves_as_arrays(params, scenario, cfg)
    p_axis = 0 if batch_params else None
    s_axis = 0 if batch_scenario else None
    fn = _batched(p_axis, s_axis)
    status, summary, hist, y_end, stats = fn(params, scenario, cfg)
    return Result(status=status, summary=summary, history=hist, final_state=y_end, stats=stats)


def _batched(p_axis, s_axis):
    key = (p_axis, s_axis)
    if key not in _BATCHED:
        _BATCHED[key] = eqx.filter_jit(eqx.filter_vmap(_solve, in_axes=(p_axis, s_axis, None)))
    return _BATCHED[key]


_BATCHED: dict = {}


def _float_leaves_as_arrays(*trees):
    """Python-float leaves -> float64 arrays: `eqx.filter_jit` treats Python floats as
    static, so without this every new parameter value, gain or tolerance recompiles."""
    def conv(x):
        return jnp.asarray(x, dtype=jnp.float64) if isinstance(x, float) else x

    return jax.tree.map(conv, trees)


def _config(config, overrides) -> SolverConfig:
    cfg = config or SolverConfig()
    if overrides:
        unknown = set(overrides) - set(SolverConfig.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown solver option(s): {', '.join(sorted(unknown))}")
        cfg = dataclasses.replace(cfg, **overrides)
    return cfg


def summary_to_json(result: Result) -> dict:
    """The summary of a single (unbatched) result as plain JSON-ready values (SI; angles
    in degrees where the key says so).  Non-finite values (e.g. after a solver failure,
    or no sample below 3 km) become None (JSON null)."""
    nan_to_none = lambda x: x if np.isfinite(x) else None  # noqa: E731
    s = {k: nan_to_none(float(np.asarray(v))) for k, v in result.summary.items()}
    deg = lambda x: None if x is None else float(np.degrees(x))  # noqa: E731
    status = Status(int(np.asarray(result.status)))
    return {
        "status": status.name.lower(),
        "retrieval_time_s": s["retrieval_time_s"],
        "orbits": s["orbits"],
        "impulse_Ns": {
            "alpha": s["impulse_alpha_Ns"],
            "gamma": s["impulse_gamma_Ns"],
            "c": s["impulse_c_Ns"],
            "total": s["impulse_total_Ns"],
        },
        "min_tension_N": s["min_tension_N"],
        "min_tension_length_m": s["min_tension_length_m"],
        "min_tension_below_3km_N": s["min_tension_below_3km_N"],
        "mean_tension_below_3km_N": s["mean_tension_below_3km_N"],
        "max_tension_below_3km_N": s["max_tension_below_3km_N"],
        "slack_length_m": s["slack_length_m"],
        "max_abs_alpha_minus_pi_deg": deg(s["max_abs_alpha_minus_pi_rad"]),
        "max_abs_gamma_deg": deg(s["max_abs_gamma_rad"]),
        "final_abs_alpha_minus_pi_deg": deg(s["final_abs_alpha_minus_pi_rad"]),
        "final_abs_gamma_deg": deg(s["final_abs_gamma_rad"]),
        "final_length_m": s["final_length_m"],
        "steps": int(np.asarray(result.stats["num_steps"])),
    }
