"""The optimal-thrust problem (issue 15): the open-loop thrust history, its constraint
functions and augmented Lagrangian against hand values, the gradient of the objective
against central differences, and a short problem whose optimum beats the paper's
feedback thrust on impulse while the exact re-simulation meets every constraint."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax import optimal as op
from tether_jax.model import (
    ThrustHistory,
    apply_limit,
    context,
    raw_thrusts,
    uniform_history,
    unpack,
)


def test_thrust_history_is_linear_between_knots_and_constant_beyond():
    h = ThrustHistory(
        jnp.array([0.0, 2.0, 4.0]), jnp.array([[0.0, 2.0, -2.0], [1.0, 1.0, 1.0], [3.0, 0.0, 0.0]])
    )
    # eta = -s
    np.testing.assert_allclose(
        np.asarray(h(jnp.asarray(-1.0))), [1.0, 1.0, 1.5], rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(
        np.asarray(h(jnp.asarray(-3.0))), [0.0, 1.0, 0.0], rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(np.asarray(h(jnp.asarray(0.5))), [0.0, 1.0, 3.0], rtol=0, atol=0)
    np.testing.assert_allclose(np.asarray(h(jnp.asarray(-9.0))), [-2.0, 1.0, 0.0], rtol=0, atol=0)
    g = uniform_history(6.0, 4)
    np.testing.assert_allclose(np.asarray(g.s_knots), [0.0, 2.0, 4.0, 6.0])
    assert np.asarray(g.values).shape == (3, 4) and not np.any(np.asarray(g.values))


@pytest.mark.parametrize(
    "knots, values, match",
    [
        ([0.0], [[0.0]] * 3, ">= 2 knots"),
        ([0.0, 1.0, 1.0], np.zeros((3, 3)), "strictly increasing"),
        ([0.0, 1.0], np.zeros((2, 2)), r"shape \(3, 2\)"),
        ([0.0, 1.0], [[0.0, np.nan]] * 3, "finite"),
    ],
)
def test_thrust_history_rejects_bad_grids(knots, values, match):
    with pytest.raises(ValueError, match=match):
        ThrustHistory(jnp.asarray(knots), jnp.asarray(values))


def _state(scenario):
    p = tj.paper_params()
    y = tj.model.initial_state(scenario.q0, scenario.qd0)
    y = y.at[tj.model.ETA].set(math.log(0.3))  # L = 30 km
    y = y.at[tj.model.QD].set(jnp.linspace(-0.02, 0.03, 8))
    q, qd, eta = unpack(y)
    return p, y, q, qd, eta


def test_feedforward_adds_to_the_feedback_thrust_before_saturation():
    sc = tj.get_scenario("fig2")
    p, y, q, qd, eta = _state(sc)
    sys0 = tj.System(p, sc.control, sc.schedule, sc.options)
    ctx = context(sys0, 0.0, q, qd, eta)
    T_fb = np.asarray(raw_thrusts(sys0, 0.0, q, qd, ctx))
    s = -math.log(0.3)  # ln(L_i / L)
    hist = ThrustHistory(jnp.array([0.0, 2 * s]), jnp.array([[0.0, 2.0], [0.0, -8.0], [6.0, 6.0]]))
    ctl = dataclasses.replace(sc.control, feedforward=hist)
    sys1 = tj.System(p, ctl, sc.schedule, sc.options)
    T = np.asarray(raw_thrusts(sys1, 0.0, q, qd, ctx))
    np.testing.assert_allclose(T - T_fb, [1.0, -4.0, 6.0], rtol=0, atol=1e-12)
    # the sum is saturated at +-T_max (5 N), not the feedforward alone
    applied = np.asarray(apply_limit(sys1, ctx, jnp.asarray(T)))
    np.testing.assert_allclose(applied, np.clip(T, -5.0, 5.0), rtol=0, atol=0)
    # a zero history leaves the vector field bit for bit
    zero = dataclasses.replace(sc.control, feedforward=uniform_history(5.0, 7))
    f0 = np.asarray(tj.vector_field(0.0, y, sys0))
    fz = np.asarray(tj.vector_field(0.0, y, tj.System(p, zero, sc.schedule, sc.options)))
    np.testing.assert_array_equal(f0, fz)


def _hand_problem():
    ref_end = {
        "alpha_rad": 0.02,
        "gamma_rad": 1e-5,  # below its floor: the bound is the floor (0.05 deg)
        "alpha_rate": 0.01,
        "gamma_rate": 0.004,
        "A_amplitude": 2e-4,
        "B_amplitude": 3e-4,
    }
    q_end = np.zeros(8)
    q_end[6] = 4e-5  # C1 at the end
    p = dataclasses.replace(tj.paper_params(), L_final=50e3)
    prob = op.problem(
        p,
        tj.get_scenario("fig2"),
        n_knots=5,
        reference_end=ref_end,
        reference_q_end=q_end,
        reference_impulse_Ns=1000.0,
        end_margin=0.0,
    )
    return p, prob, ref_end


def test_problem_bounds_rates_and_constraints_against_hand_values():
    p, prob, ref = _hand_problem()
    b = dict(zip(op.END_NAMES, np.asarray(prob.bounds), strict=True))
    assert b["gamma_rad"] == pytest.approx(math.radians(0.05), rel=1e-15)
    for n in ("alpha_rad", "alpha_rate", "gamma_rate", "A_amplitude", "B_amplitude"):
        assert b[n] == ref[n]
    # the default aims 1 % inside the required bounds
    inner = op.problem(
        p,
        tj.get_scenario("fig2"),
        n_knots=5,
        reference_end=ref,
        reference_q_end=np.eye(8)[6] * 4e-5,  # C1 = 4e-5 at the end, as in _hand_problem
        reference_impulse_Ns=1000.0,
    )
    np.testing.assert_allclose(np.asarray(inner.bounds), 0.99 * np.asarray(prob.bounds), rtol=1e-15)
    # omega_i = i pi Omega sqrt(C1), Omega^2 = EA / (rho_t L^2 omega^2) on a circular orbit
    Omega = math.sqrt(float(p.EA) / (float(p.rho_t) * 50e3**2 * float(p.orbit_rate) ** 2))
    w1 = math.pi * Omega * math.sqrt(4e-5)
    np.testing.assert_allclose(np.asarray(prob.mode_rates), [w1, 2 * w1], rtol=1e-12)
    # the open-loop scenario: zero gains, always on, the hard clip, zero knots
    ctl = prob.scenario.control
    assert float(ctl.gains.K_c) == 0.0 and float(ctl.gains.L_T) == 0.0
    assert float(ctl.L_on) >= 1e12 and ctl.limit.sharpness is None
    np.testing.assert_allclose(
        np.asarray(ctl.feedforward.s_knots), np.linspace(0, math.log(2.0), 5)
    )
    # a hand-made solve_case output
    q = np.zeros(8)
    q[0], q[1], q[2], q[3], q[4], q[5] = math.pi + 0.03, -0.0004, 3e-4, 0.0, 0.0, 1e-4
    qd = np.zeros(8)
    qd[0], qd[1], qd[5] = -0.005, 0.002, 2 * w1 * 2e-4
    W = float(prob.objective.tension_window)
    m = {
        "tension_integral_rad": jnp.asarray(0.5 * W),
        "s_final": jnp.asarray(math.log(2.0)),
        "s_end": jnp.asarray(0.75 * math.log(2.0)),
        "final_q": jnp.asarray(q),
        "final_qd": jnp.asarray(qd),
    }
    c = dict(zip(op.CONSTRAINTS, np.asarray(op.constraints(m, prob)), strict=True))
    hand = {
        "tension": math.log1p(0.5) - 0.05,
        "complete": 0.25,
        "alpha_rad": 0.03 / 0.02 - 1,
        "gamma_rad": 0.0004 / math.radians(0.05) - 1,
        "alpha_rate": 0.005 / 0.01 - 1,
        "gamma_rate": 0.002 / 0.004 - 1,
        "A_amplitude": 3e-4 / 2e-4 - 1,
        "B_amplitude": math.sqrt(1e-4**2 + (2e-4) ** 2) / 3e-4 - 1,
    }
    for n in op.CONSTRAINTS:
        assert c[n] == pytest.approx(hand[n], rel=1e-9, abs=1e-12), n


def test_augmented_lagrangian_and_multiplier_update_against_hand_values():
    c = jnp.array([0.5, -1.0, -0.1])
    lam = jnp.array([1.0, 2.0, 0.0])
    rho = 4.0
    # max(0, c + lam/rho) = (0.75, 0, 0); (lam/rho)^2 = (1/16, 1/4, 0)
    hand = 2.0 + 0.5 * 4.0 * (0.75**2 - 1 / 16 - 1 / 4)
    assert float(op.lagrangian_value(2.0, c, lam, rho)) == pytest.approx(hand, rel=1e-15)
    np.testing.assert_allclose(op.update_multipliers(lam, c, rho), [3.0, 0.0, 0.0])


def test_settings_and_problem_reject_bad_values():
    with pytest.raises(ValueError, match="smoothing"):
        op.OptimalSettings(smoothing=(1e-3, 1e-2))
    with pytest.raises(ValueError, match="inner"):
        op.OptimalSettings(inner=0)
    _, prob, ref = _hand_problem()
    with pytest.raises(ValueError, match="reference_end lacks"):
        op.problem(
            tj.paper_params(),
            tj.get_scenario("fig2"),
            reference_end={},
            reference_q_end=np.zeros(8),
            reference_impulse_Ns=1.0,
        )
    with pytest.raises(ValueError, match="shape"):
        op.optimize(prob, np.zeros((3, 4)), progress=False)
    s = op.OptimalSettings(outer=3, smoothing=(0.1, 0.001))
    assert [s.smoothing_at(k) for k in range(3)] == pytest.approx([0.1, 0.01, 0.001], rel=1e-12)


# ---- the short problem: Fig. 2 from 100 to 50 km, 24 knots per thruster -----------------


def _window_problem(p, sc, summary, end, r, **kw):
    return op.problem(
        p,
        sc,
        n_knots=24,
        reference_end=end,
        reference_q_end=np.asarray(r.final_state)[:8],
        reference_impulse_Ns=summary["impulse_total_Ns"],
        **kw,
    )


@pytest.fixture(scope="module")
def short_problem():
    p = dataclasses.replace(tj.paper_params(), L_final=50e3)
    sc = tj.get_scenario("fig2")
    summary, end, r = op.reference_run(p, sc)
    prob = _window_problem(p, sc, summary, end, r)
    start = op.history_on_knots(r, p, prob.scenario.control.feedforward.s_knots)
    return prob, summary, start, (p, sc, end, r)


@pytest.mark.slow
@pytest.mark.xdist_group("optimal")
def test_gradient_of_the_lagrangian_matches_central_differences(short_problem):
    """d Phi / d T_k for three knots (one per thruster) against central differences of
    the same compiled function, every multiplier 1 (each constraint term in play), at the
    start point (h = 1e-3 N, tolerance 1 %).  The solves run at rtol 1e-9: at the
    problem's rtol 1e-6 the differences carry the step-size controller's noise (measured:
    0.201 by differences against 0.227 by AD for T_alpha at knot 5; 0.2274 against 0.2270
    at 1e-9)."""
    _, summary, start, (p, sc, end, r) = short_problem
    prob = _window_problem(p, sc, summary, end, r, rtol=1e-9, atol=1e-11)
    vg = op.lagrangian_value_and_grad
    lam = jnp.ones(len(op.CONSTRAINTS))
    rho, delta = jnp.asarray(10.0), jnp.asarray(0.01)
    v = jnp.asarray(start)
    (_, _), g = vg(v, lam, rho, prob, delta)
    h = 1e-3
    for i, k in ((0, 5), (1, 12), (2, 20)):
        e = jnp.zeros_like(v).at[i, k].set(h)
        (pp, _), _ = vg(v + e, lam, rho, prob, delta)
        (pm, _), _ = vg(v - e, lam, rho, prob, delta)
        fd = (float(pp) - float(pm)) / (2 * h)
        assert float(g[i, k]) == pytest.approx(fd, rel=1e-2), (i, k)


@pytest.mark.slow
@pytest.mark.xdist_group("optimal")
def test_short_problem_optimum_beats_the_feedback_thrust_and_meets_every_constraint(
    short_problem, tmp_path
):
    """From the paper's feedback thrust (cell means on the knots), 60 iterations; the
    best feasible iterate, re-simulated by `simulate` (|T| exact, hard clip), needs less
    impulse than the paper's gains and meets every requirement: reaches L_final, the
    minimum tension above 0.2 N, each end quantity within its bound."""
    prob, ref, start, _ = short_problem
    settings = op.OptimalSettings(outer=6, inner=10, learning_rate=0.002, penalty=100.0)
    res = op.optimize(prob, start, settings, checkpoint=tmp_path / "ck.json", progress=False)
    assert res.feasible
    summary, end, r = op.resimulate(prob, res.values)
    assert int(r.status) == int(tj.Status.REACHED_FINAL_LENGTH)
    assert summary["impulse_total_Ns"] < 0.99 * ref["impulse_total_Ns"]
    assert summary["min_tension_N"] > 0.2
    for n, b in zip(op.END_NAMES, np.asarray(prob.bounds), strict=True):
        assert end[n] <= b, (n, end[n], b)
    assert np.all(np.abs(res.values) <= float(prob.params.thrust_limit))
    # resume: a finished run continued to more rounds starts where it stopped
    more = dataclasses.replace(settings, outer=7)
    seen = []
    op.optimize(
        prob, start, more, checkpoint=tmp_path / "ck.json", resume=True, progress=seen.append
    )
    assert [e["iteration"] for e in seen] == list(range(60, 70))


def _synthetic_study():
    names = op.END_NAMES
    hist = {"t_s": [0.0, 100.0, 200.0], "L_m": [1e5, 8e4, 5e4], "T_alpha": [1.0, 2.0, 1.0]}
    hist.update({"T_gamma": [0.0, 0.1, 0.0], "T_c": [3.0, 2.0, 1.0]})
    summ = {
        "impulse_alpha_Ns": 600.0,
        "impulse_gamma_Ns": 100.0,
        "impulse_c_Ns": 300.0,
        "impulse_total_Ns": 1000.0,
        "min_tension_N": 5.0,
        "retrieval_time_s": 200.0,
        "final_length_m": 5e4,
    }
    end = {n: 1e-3 for n in names}
    met = {
        "reached_final_length": True,
        "min_tension_above_floor": True,
        **{n: True for n in names},
        "all": True,
    }
    run = {
        "label": "paper-4",
        "start": "paper",
        "n_knots": 4,
        "summary": {**summ, "impulse_total_Ns": 900.0},
        "end": end,
        "met": met,
        "impulse_ratio_to_reference": 0.9,
        "iterations": 1,
        "best_iteration": 0,
        "seconds": 2.0,
        "history": [
            {
                "iteration": 0,
                "impulse_Ns": 950.0,
                "max_violation": 0.1,
                "penalty": 100.0,
                "smoothing_N": 0.05,
            }
        ],
        "thrust_history": hist,
    }
    bad = {**run, "label": "zero-4", "met": {**met, "gamma_rate": False, "all": False}}
    return {
        "format": op.STUDY_FORMAT,
        "settings": {
            "scenario": "fig2",
            "longitudinal": "full",
            "optimal": {
                "outer": 1,
                "inner": 1,
                "learning_rate": 0.002,
                "penalty": 100.0,
                "smoothing": [0.05, 0.001],
            },
        },
        "L_final_m": 5e4,
        "reference": {"summary": summ, "end": end, "met": met, "thrust_history": hist},
        "bounds": {n: 2e-3 for n in names},
        "runs": [run, bad],
        "best": "paper-4",
        "impulse_spread_Ns": [900.0, 900.0],
    }


def test_requirements_and_the_report_from_a_hand_made_study(tmp_path):
    import json

    from tether_jax.reports.optimal_doc import write_report

    b = {n: 1.0 for n in op.END_NAMES}
    e = {n: 0.5 for n in op.END_NAMES}
    met = op.requirements_met({"min_tension_N": 0.21}, e, b, int(tj.Status.REACHED_FINAL_LENGTH))
    assert met["all"]
    met = op.requirements_met(
        {"min_tension_N": 0.19}, {**e, "gamma_rad": 1.5}, b, int(tj.Status.SLACK)
    )
    assert not met["all"] and not met["reached_final_length"]
    assert not met["min_tension_above_floor"] and not met["gamma_rad"] and met["alpha_rad"]
    path = tmp_path / "study.json"
    path.write_text(json.dumps(_synthetic_study()))
    report = write_report([path], tmp_path / "docs" / "optimal.md", tmp_path / "docs" / "fig")
    text = report.read_text()
    assert "Best open-loop solution found: 900.0 N s (paper-4), 10.0 % below" in text
    assert "| open loop, zero-4 |" in text and "no: gamma_rate" in text
    assert (tmp_path / "docs" / "fig" / "fig2-50000m" / "thrusts.png").stat().st_size > 1000
    assert "](fig/fig2-50000m/thrusts.png)" in text


def test_knots_uniform_in_time_against_a_hand_schedule():
    """L = L_i exp(-t^2 / 1e6): s = t^2 / 1e6, so knots at equal times t_k = k T / (n-1)
    sit at s_k = t_k^2 / 1e6 (the saved points are dense enough for the linear
    interpolation to be within 1e-4)."""
    import types

    p = dataclasses.replace(tj.paper_params(), L_final=100e3 * math.exp(-4.0))
    t = np.linspace(0.0, 2000.0, 4001)
    L = 100e3 * np.exp(-(t**2) / 1e6)
    run = types.SimpleNamespace(history={"t": np.append(t, np.nan), "L": np.append(L, np.nan)})
    knots = op.knots_uniform_in_time(run, p, 5)
    np.testing.assert_allclose(knots, [0.0, 0.25, 1.0, 2.25, 4.0], atol=1e-4)
    assert knots[0] == 0.0 and knots[-1] == pytest.approx(4.0, rel=1e-12)


def test_committed_report_is_what_the_committed_studies_render():
    """docs/optimal.md equals `optimal-report`'s rendering of docs/figures/optimal/*/study.json
    and benchmarks/results/optimal.json (no stale page after a study or a code change)."""
    import json
    from pathlib import Path

    from tether_jax.reports.optimal_doc import render

    root = Path(__file__).resolve().parents[1]
    figures = root / "docs" / "figures" / "optimal"
    studies = [json.loads(p.read_text()) for p in sorted(figures.glob("*/study.json"))]
    assert studies, "no committed optimal-thrust study"
    report = root / "docs" / "optimal.md"
    text = render(studies, report, figures, root / "benchmarks" / "results" / "optimal.json")
    assert report.read_text() == text, "run `tether-jax optimal-report` and commit"
    for st in studies:  # every study has a run meeting every requirement below the paper
        best = next(r for r in st["runs"] if r["label"] == st["best"])
        assert best["met"]["all"] and best["impulse_ratio_to_reference"] < 1.0
