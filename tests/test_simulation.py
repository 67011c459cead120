"""simulate(): events, status codes, batching (vmap vs loop), input validation."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.model import Control, Gain, Gains

SHORT = dict(rtol=1e-6, atol=1e-8, n_save=201)


@pytest.fixture(scope="module")
def short_params():
    # 100 km -> 20 km: the cheap (non-stiff) part of the retrieval, ~1,500 steps
    return tj.paper_params(L_final=20e3)


def _masses(values):
    return tj.stack([tj.paper_params(L_final=20e3, m_s=m) for m in values])


def test_reaches_final_length_event(short_params):
    r = tj.simulate(short_params, tj.get_scenario("fig2"), **SHORT)
    assert int(r.status) == tj.Status.REACHED_FINAL_LENGTH
    # the event is root-found: final length equals L_final to the root finder's tolerance
    assert float(r.summary["final_length_m"]) == pytest.approx(20e3, rel=1e-8)
    # exponential retrieval: t = ln(L_i / L_f) / (|c~| omega) exactly (e = 0)
    t_exact = np.log(5.0) / (0.36 * 1.1e-3)
    assert float(r.summary["retrieval_time_s"]) == pytest.approx(t_exact, rel=1e-8)
    # invariant: |T| <= 5 N per thruster, so impulse <= 3 * 5 N * t
    assert float(r.summary["impulse_total_Ns"]) <= 15.0 * t_exact


def test_vmap_batch_equals_python_loop(short_params):
    masses = [150.0, 170.0, 200.0]
    sc = tj.get_scenario("fig2")
    batch = tj.simulate_batch(_masses(masses), sc, **SHORT)
    for i, m in enumerate(masses):
        one = tj.simulate(tj.paper_params(L_final=20e3, m_s=m), sc, **SHORT)
        assert int(batch.status[i]) == int(one.status)
        for key, rel in (
            ("impulse_total_Ns", 2e-4),
            ("retrieval_time_s", 1e-8),
            ("max_abs_gamma_rad", 2e-4),
            ("min_tension_N", 1e-2),
        ):
            # vmap compiles different fused kernels, so rounding differs at 1e-16 and the
            # adaptive step sequences drift apart: agreement is to the solver tolerance
            # (2e-4), and for the minimum tension (an extremum sampled at 4 points per
            # step of a fast oscillation) to the sampling resolution, about 1 %
            assert float(batch.summary[key][i]) == pytest.approx(
                float(one.summary[key]), rel=rel
            ), key


def test_failure_is_per_member_status(short_params):
    # max_steps too small: every member reports SOLVER_FAILURE, nothing raises
    sc = tj.get_scenario("fig2")
    r = tj.simulate_batch(
        _masses([150.0, 170.0]), sc, rtol=1e-6, atol=1e-8, n_save=11, max_steps=50
    )
    assert np.all(np.asarray(r.status) == tj.Status.SOLVER_FAILURE)


def test_slack_event_stops_the_run():
    # no thrusters, a fast retrieval from a tether started almost unstretched: the
    # longitudinal oscillation drives an end strain through zero quickly
    p = tj.paper_params(L_final=20e3)
    z = Gain()
    gains = Gains(z, z, z, z, z, z, z, K_c=0.0, L_T=0.0)
    sc = tj.get_scenario("fig2")
    q0 = jnp.asarray(sc.q0).at[6].set(1e-5).at[7].set(0.0)
    slack_sc = tj.Scenario(
        name="slack",
        q0=q0,
        qd0=sc.qd0,
        schedule=sc.schedule,
        control=Control(gains=gains, L_on=0.0),
        options=sc.options,
    )
    r = tj.simulate(p, slack_sc, **SHORT)
    assert int(r.status) == tj.Status.SLACK
    L_slack = float(r.summary["slack_length_m"])
    assert 20e3 < L_slack <= 100e3
    # at the event, the minimum end strain is zero to root-finding precision
    from tether_jax.model import end_strains

    eps = end_strains(r.final_state[:8])
    assert min(float(eps[0]), float(eps[1])) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.slow
def test_slack_with_a_failed_event_root_find_is_slack():
    """Sample 12 of examples/sweeps/fig2-dispersions.toml goes slack near 850 m while
    the end tension oscillates with the C2 mode; the slack event's Newton root find
    does not converge there (diffrax: nonlinear_max_steps_reached).  The sign change
    was detected over the last step and Newton's iterates are clipped to that step, so
    the run is SLACK (it used to be reported as SOLVER_FAILURE), at the length the
    quasi-static model finds within 10 %."""
    from tether_jax import sweep

    spec = sweep.load_spec("examples/sweeps/fig2-dispersions.toml")
    p, sc = sweep.sample_inputs(spec, 12)
    r = tj.simulate(p, sc)
    assert int(r.status) == tj.Status.SLACK
    L = float(r.summary["slack_length_m"])
    assert L == pytest.approx(851.0, rel=0.1)  # QS sweep of this sample: 851 m
    assert float(r.summary["min_tension_N"]) < 0.01


def test_unknown_solver_option_is_rejected(short_params):
    with pytest.raises(TypeError, match="rtoll"):
        tj.simulate(short_params, tj.get_scenario("fig2"), rtoll=1e-3)


@pytest.mark.parametrize(
    "bad", [dict(rtol=-1.0), dict(atol=0.0), dict(max_steps=0), dict(n_save=1)]
)
def test_bad_solver_config(bad):
    with pytest.raises(ValueError):
        tj.SolverConfig(**bad)


def test_bad_scenario_inputs():
    sc = tj.get_scenario("fig2")
    with pytest.raises(ValueError, match="q0"):
        tj.Scenario(
            name="x", q0=np.zeros(7), qd0=np.zeros(8), schedule=sc.schedule, control=sc.control
        )
    # concrete jax arrays are validated too (they are not tracers)
    with pytest.raises(ValueError, match="qd0"):
        tj.Scenario(
            name="x", q0=sc.q0, qd0=jnp.full(8, jnp.nan), schedule=sc.schedule, control=sc.control
        )
    with pytest.raises(ValueError, match="rtol"):
        tj.SolverConfig(rtol=jnp.asarray(-1.0))
    with pytest.raises(ValueError, match="unknown scenario"):
        tj.get_scenario("fig9")
    with pytest.raises(ValueError, match="c_tilde"):
        tj.schedules.Exponential(c_tilde=0.2)


def test_tsit5_agrees_with_dopri8(short_params):
    sc = tj.get_scenario("fig2")
    a = tj.simulate(short_params, sc, **SHORT)
    b = tj.simulate(short_params, sc, solver=diffrax.Tsit5(), rtol=1e-7, atol=1e-9, n_save=201)
    assert float(b.summary["impulse_total_Ns"]) == pytest.approx(
        float(a.summary["impulse_total_Ns"]), rel=1e-3
    )


def test_eccentric_orbit_time_follows_kepler():
    # general eccentricity: dt/dtheta = 1/thetadot(theta); the elapsed time at the end
    # must equal Kepler's time of flight from true anomaly 0 to theta_end
    e = 0.05
    p = tj.paper_params(L_final=50e3, eccentricity=e)
    r = tj.simulate(p, tj.get_scenario("fig2"), **SHORT)
    theta = float(r.summary["retrieval_angle_rad"])
    E = 2 * np.arctan(np.sqrt((1 - e) / (1 + e)) * np.tan(theta / 2))
    E = E + 2 * np.pi * np.floor((theta + np.pi) / (2 * np.pi))  # unwrap past pi
    t_kepler = (E - e * np.sin(E)) / p.orbit_rate
    assert float(r.summary["retrieval_time_s"]) == pytest.approx(t_kepler, rel=1e-7)
    assert int(r.status) == tj.Status.REACHED_FINAL_LENGTH


# ---- segments, progress, invalid inputs, clear errors --------------------------------

SEGMENT_RUN = dict(rtol=1e-6, atol=1e-8)  # package defaults otherwise (shared programs)


@pytest.fixture(scope="module")
def to_30km():
    return tj.paper_params(L_final=30e3)


def test_segmented_run_takes_the_same_steps_bit_for_bit(to_30km):
    """`simulate` integrates in segments of `segment_steps` and continues each exactly
    (step size, controller and solver states carried): the result is bit-identical to
    one uninterrupted solve of the same program."""
    sc = tj.get_scenario("fig2")
    many = tj.simulate(to_30km, sc, segment_steps=150, **SEGMENT_RUN)  # ~6 segments
    one = tj.simulate(to_30km, sc, segment_steps=10**7, **SEGMENT_RUN)
    assert int(many.stats["num_steps"]) > 5 * 150
    assert int(many.status) == int(one.status) == tj.Status.REACHED_FINAL_LENGTH
    np.testing.assert_array_equal(np.asarray(many.final_state), np.asarray(one.final_state))
    for k in one.summary:
        np.testing.assert_array_equal(np.asarray(many.summary[k]), np.asarray(one.summary[k]))
    for k in one.history:
        np.testing.assert_array_equal(np.asarray(many.history[k]), np.asarray(one.history[k]))
    for k in one.stats:
        assert int(many.stats[k]) == int(one.stats[k])


def test_a_segmented_run_traces_and_compiles_one_segment_program(to_30km, monkeypatch):
    """Every segment of `simulate` runs the same program: the first segment's carry held
    a Python bool (the step-size controller's init) where later ones hold a traced one,
    and each `simulate` traced and compiled its segment program twice (seen in the
    compile log of a warm `tether-jax simulate fig4`: two `_run_segment` cache keys).
    Traced here with the exported programs off (`solve._exported`: a warm process
    traces nothing); then the exported program, loaded or exported by this call, gives
    the traced one's result bit for bit."""
    import jax

    from tether_jax.solve import _exported, _simulate

    jax.clear_caches()  # no program of an earlier test reused
    calls = []
    real = _simulate._segment

    def counting(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setenv(_exported.EXPORTS_ENV, "off")
    monkeypatch.setattr(_simulate, "_segment", counting)
    r = tj.simulate(to_30km, tj.get_scenario("fig2"), segment_steps=150, **SEGMENT_RUN)
    assert int(r.stats["num_steps"]) > 5 * 150  # ~6 segments
    assert len(calls) == 1
    monkeypatch.undo()
    if _exported.exports_folder() is None:
        return  # the compilation cache, and with it the exported programs, are off
    e = tj.simulate(to_30km, tj.get_scenario("fig2"), segment_steps=150, **SEGMENT_RUN)
    assert any(_simulate._run_segment.exported_programs.values())  # the exported path ran
    for name in ("summary", "history", "final_state", "stats"):
        a, b = getattr(r, name), getattr(e, name)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


def test_max_steps_counts_whole_segments(to_30km):
    sc = tj.get_scenario("fig2")
    r = tj.simulate(to_30km, sc, max_steps=300, segment_steps=150, **SEGMENT_RUN)
    assert int(r.status) == tj.Status.SOLVER_FAILURE
    assert int(r.stats["num_steps"]) == 300


def test_progress_off_a_terminal_is_a_few_plain_lines(to_30km, capsys):
    tj.simulate(to_30km, tj.get_scenario("fig2"), segment_steps=150, progress=True, **SEGMENT_RUN)
    lines = capsys.readouterr().err.strip().splitlines()
    assert 2 <= len(lines) <= 4, lines  # 25/50/75 % as reached, then the end
    assert all(line.startswith("fig2: ") for line in lines)
    assert "reached_final_length" in lines[-1] and "L 30.0 km" in lines[-1]
    assert "%/s" not in "".join(lines) and "\r" not in "".join(lines)


def test_progress_percent_is_the_share_of_ln_length():
    from tether_jax.progress import RetrievalProgress

    bar = RetrievalProgress("x", 100e3, 250.0, enabled=False)
    assert bar.percent(100e3) == 0.0 and bar.percent(250.0) == 100.0
    assert bar.percent(np.sqrt(100e3 * 250.0)) == pytest.approx(50.0)
    assert bar.percent(float("nan")) == 0.0


def test_progress_off_a_terminal_is_one_line_per_mark_crossed():
    """Off a terminal the progress is a few plain lines: one for the highest of the 25/50/
    75 % marks a segment crossed (a long segment may cross two: one line, not two), and
    the outcome."""
    import io

    from tether_jax.progress import RetrievalProgress

    out = io.StringIO()
    bar = RetrievalProgress("fig4", 100e3, 250.0, stream=out, tty=False)
    bar.update(np.sqrt(100e3 * 250.0) * 0.9, 100.0, 4096)  # 50-something %: 25 and 50
    bar.update(300.0, 200.0, 8192)  # 97 %: 75
    bar.close("reached_final_length")
    lines = out.getvalue().splitlines()
    assert [ln.split(" (")[0] for ln in lines[:2]] == ["fig4: 50 %", "fig4: 75 %"]
    assert len(lines) == 3 and "reached_final_length" in lines[2]


def test_inputs_that_bypass_the_constructors_are_refused_at_the_boundary(to_30km):
    import equinox as eqx

    sc = tj.get_scenario("fig4")
    for value, needle in ((jnp.nan, "Params.m_s must be finite"), (-1.0, "Params.m_s must be > 0")):
        bad = eqx.tree_at(lambda p: p.m_s, to_30km, jnp.asarray(value))
        with pytest.raises(ValueError, match=needle):
            tj.simulate(bad, sc)
    bad_sc = eqx.tree_at(lambda s: s.schedule.law.c_tilde, sc, jnp.asarray(0.5))
    with pytest.raises(ValueError, match="c_tilde"):
        tj.simulate(to_30km, bad_sc)


def test_invalid_inputs_inside_compiled_code_are_a_status_without_steps(to_30km):
    """Traced inputs cannot be checked by the constructors: the compiled solve reports
    INVALID_INPUT for a NaN or non-physical member without integrating it (no hang, no
    full solve), and the other members are unaffected."""
    import equinox as eqx

    from tether_jax.solve import solve

    sc = tj.get_scenario("fig2")
    cfg = tj.SolverConfig(n_save=11)
    m = jnp.asarray([170.0, jnp.nan, -1.0])
    ecc = jnp.asarray([0.0, 0.0, 0.0])
    base = tj.stack([to_30km] * 3)
    batch = eqx.tree_at(lambda p: (p.m_s, p.eccentricity), base, (m, ecc))
    status, summary, _, _, stats = eqx.filter_jit(eqx.filter_vmap(solve, in_axes=(0, None, None)))(
        batch, sc, cfg
    )
    assert [int(s) for s in status] == [
        tj.Status.REACHED_FINAL_LENGTH,
        tj.Status.INVALID_INPUT,
        tj.Status.INVALID_INPUT,
    ]
    assert [int(n) for n in stats["num_steps"]][1:] == [0, 0]
    assert np.isfinite(float(summary["impulse_total_Ns"][0]))


def test_unknown_solver_name_is_a_clear_error(to_30km):
    with pytest.raises(ValueError, match="unknown solver 'euler'; known: dopri8"):
        tj.simulate(to_30km, tj.get_scenario("fig2"), solver="euler")
    with pytest.raises(ValueError, match="adaptive diffrax solver"):
        tj.SolverConfig(solver=diffrax.Euler())
    assert isinstance(tj.SolverConfig(solver="tsit5").solver, diffrax.Tsit5)


def test_batches_and_stacks_are_checked_with_clear_errors(to_30km):
    sc = tj.get_scenario("fig2")
    pair = tj.stack([to_30km, to_30km])
    with pytest.raises(ValueError, match="use simulate_batch"):
        tj.simulate(pair, sc)
    with pytest.raises(ValueError, match="at least one tree"):
        tj.stack([])
    with pytest.raises(ValueError, match="differ in structure"):
        tj.stack([to_30km, sc])
    three = tj.stack([sc, sc, sc])
    with pytest.raises(ValueError, match="params has 2 members, scenario has 3 members"):
        tj.simulate_batch(pair, three, batch_scenario=True)
    with pytest.raises(ValueError, match="not batched"):
        tj.simulate_batch(to_30km, sc)
    with pytest.raises(TypeError, match="SolverConfig"):
        tj.simulate(to_30km, sc, config="fast")


def test_looped_runge_kutta_step_equals_diffrax_step_to_rounding():
    """The package's Dopri8/Tsit5/Dopri5 (`solve.LoopedDopri8`, ...) take diffrax's
    step with the stage combination as one loop of elementwise sums (no transposes under
    vmap): the same step to rounding, and the same dense output."""
    from tether_jax import model
    from tether_jax.solve import LoopedDopri5, LoopedDopri8, LoopedTsit5

    p = tj.paper_params()
    sc = tj.get_scenario("fig4")
    sys_ = model.System(p, sc.control, sc.schedule, sc.options)
    y0 = model.initial_state(sc.q0, sc.qd0)
    term = diffrax.ODETerm(model.vector_field)
    for ref, new in (
        (diffrax.Dopri8(), LoopedDopri8()),
        (diffrax.Tsit5(), LoopedTsit5()),
        (diffrax.Dopri5(), LoopedDopri5()),
    ):
        y_r, e_r, d_r, s_r, _ = ref.step(
            term, 0.0, 0.01, y0, sys_, ref.init(term, 0.0, 0.01, y0, sys_), False
        )
        y_n, e_n, d_n, s_n, _ = new.step(
            term, 0.0, 0.01, y0, sys_, new.init(term, 0.0, 0.01, y0, sys_), False
        )
        np.testing.assert_allclose(np.asarray(y_n), np.asarray(y_r), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.asarray(e_n), np.asarray(e_r), rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(d_n["k"]), np.asarray(d_r["k"]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(s_n[1]), np.asarray(s_r[1]), rtol=1e-12, atol=1e-13)


def test_differentiated_solves_take_diffrax_steps():
    """Forward solves take the looped steps (`SOLVERS`); the differentiable solve takes
    diffrax's own step of the same tableau (`GRAD_SOLVERS`), also when handed a looped
    solver: reverse mode recomputes steps, and the looped step's recomputation is not bit
    for bit its forward pass (`as_solver`'s note; tests/test_tuning.py checks the
    gradients against finite differences)."""
    from tether_jax import tuning
    from tether_jax.solve import GRAD_SOLVERS, SOLVERS, LoopedDopri8, SolverConfig

    assert type(SolverConfig().solver) is LoopedDopri8
    assert type(SolverConfig(solver="tsit5").solver) is SOLVERS["tsit5"]
    for name in SOLVERS:
        assert type(tuning.GradConfig(solver=name).solver) is GRAD_SOLVERS[name]
        assert type(tuning.GradConfig(solver=SOLVERS[name]()).solver) is GRAD_SOLVERS[name]
        assert issubclass(SOLVERS[name], GRAD_SOLVERS[name])
    assert type(tuning.GradConfig().solver) is diffrax.Dopri8
    with pytest.raises(ValueError, match="unknown solver"):
        tuning.GradConfig(solver="euler")
