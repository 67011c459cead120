"""simulate(): events, status codes, batching (vmap vs loop), input validation."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.control import Gain, Gains
from tether_jax.system import Control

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
        for key, rel in (("impulse_total_Ns", 2e-4), ("retrieval_time_s", 1e-8),
                         ("max_abs_gamma_rad", 2e-4), ("min_tension_N", 1e-2)):  # fmt: skip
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
    r = tj.simulate_batch(_masses([150.0, 170.0]), sc, rtol=1e-6, atol=1e-8, n_save=11,
                          max_steps=50)  # fmt: skip
    assert np.all(np.asarray(r.status) == tj.Status.SOLVER_FAILURE)


def test_slack_event_stops_the_run():
    # no thrusters, a fast retrieval from a tether started almost unstretched: the
    # longitudinal oscillation drives an end strain through zero quickly
    p = tj.paper_params(L_final=20e3)
    z = Gain()
    gains = Gains(z, z, z, z, z, z, z, K_c=0.0, L_T=0.0)
    sc = tj.get_scenario("fig2")
    q0 = jnp.asarray(sc.q0).at[6].set(1e-5).at[7].set(0.0)
    slack_sc = tj.Scenario(name="slack", q0=q0, qd0=sc.qd0, schedule=sc.schedule,
                           control=Control(gains=gains, L_on=0.0), options=sc.options)  # fmt: skip
    r = tj.simulate(p, slack_sc, **SHORT)
    assert int(r.status) == tj.Status.SLACK
    L_slack = float(r.summary["slack_length_m"])
    assert 20e3 < L_slack <= 100e3
    # at the event, the minimum end strain is zero to root-finding precision
    from tether_jax.dynamics import end_strains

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


@pytest.mark.parametrize("bad", [dict(rtol=-1.0), dict(atol=0.0), dict(max_steps=0),
                                 dict(n_save=1)])  # fmt: skip
def test_bad_solver_config(bad):
    with pytest.raises(ValueError):
        tj.SolverConfig(**bad)


def test_bad_scenario_inputs():
    sc = tj.get_scenario("fig2")
    with pytest.raises(ValueError, match="q0"):
        tj.Scenario(name="x", q0=np.zeros(7), qd0=np.zeros(8), schedule=sc.schedule,
                    control=sc.control)  # fmt: skip
    # concrete jax arrays are validated too (they are not tracers)
    with pytest.raises(ValueError, match="qd0"):
        tj.Scenario(name="x", q0=sc.q0, qd0=jnp.full(8, jnp.nan), schedule=sc.schedule,
                    control=sc.control)  # fmt: skip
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
