"""The mixed strategy (Figs. 3 and 4), its schedules, and the Eq.-18 thrusters-only run.

Paper (Control Laws and Numerical Results for Mixed Control Strategy):
Fig. 3 - rotations approach zero, transverse vibrations grow, 'when L is about 6 km, C1
becomes zero ... The computer calculation is then terminated'.  Fig. 4 - alpha - pi,
gamma, A, B and C2 go to zero, C1 and the tension stay finite in the terminal phase,
'a little less than 1.5 orbits', impulse 'around 10,000 Ns' (vs 50,000 with thrusters
alone).  After Fig. 3: with Eq. 18 from the start 'the rotations will be stable'.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.model.schedules import Mixed


def _h(result):
    h = {k: np.asarray(v) for k, v in result.history.items()}
    keep = np.isfinite(h["t"])
    return {k: v[keep] for k, v in h.items()}


# ---------- schedules -------------------------------------------------------------


@pytest.fixture(scope="module")
def mixed():
    return tj.get_scenario("fig4").schedule


def _eta_p(schedule, p, L, q=None, qd=None):
    q = jnp.asarray(tj.scenarios.MIXED_Q0) if q is None else q
    qd = jnp.zeros(8) if qd is None else qd
    return float(schedule.eta_prime(p, 0.0, q, qd, jnp.log(L / p.L_initial)))


def test_eta_prime_continuous_at_both_switches(paper, mixed):
    # a state with active Eq.-17 terms (pitch rate, B1 != B1(0), C1 != C1s)
    qd = jnp.zeros(8).at[0].set(0.05)
    q = jnp.asarray(tj.scenarios.MIXED_Q0).at[4].set(3e-3)
    for L_switch in (20e3, 10e3):
        above = _eta_p(mixed, paper, L_switch * (1 + 1e-9), q, qd)
        below = _eta_p(mixed, paper, L_switch * (1 - 1e-9), q, qd)
        assert above == pytest.approx(below, abs=1e-7), L_switch
        assert below == pytest.approx(-0.36, abs=1e-7)
    # well above the ramp the law is modulated, not c~
    assert abs(_eta_p(mixed, paper, 50e3, q, qd) + 0.36) > 1e-3


def test_uniform_phase_is_constant_reel_speed(paper, mixed):
    # eta' = c~ L2 / L  <=>  L' = c~ L2  <=>  eta'' + eta'^2 = 0
    for L in (9e3, 3e3, 300.0):
        assert _eta_p(mixed, paper, L) * L == pytest.approx(-0.36 * 10e3, rel=1e-12)


def test_eq17_eta_second_derivative_is_exact(paper, mixed):
    # the vector field differentiates eta'(state) along the trajectory (jvp); check it
    # against a centred finite difference of eta' along a short integrated arc
    sc = tj.get_scenario("fig4")
    sys_ = tj.System(paper, sc.control, sc.schedule, sc.options)
    y0 = tj.system.initial_state(sc.q0).at[8].set(0.05)  # pitch rate
    f = jax.jit(tj.vector_field)

    def eta_p(th, y):
        return sc.schedule.eta_prime(paper, th, y[:8], y[8:16], y[16])

    dy = f(0.0, y0, sys_)
    h = 1e-5
    yp, ym = y0 + h * dy, y0 - h * dy  # first-order states along the flow suffice for O(h)
    fd = (eta_p(h, yp) - eta_p(-h, ym)) / (2 * h)
    _, jvp = jax.jvp(lambda th, y: eta_p(th, y), (0.0, y0), (1.0, dy))
    assert float(jvp) == pytest.approx(float(fd), rel=1e-6)
    assert abs(float(jvp)) > 1e-6  # Eq. 17 makes eta'' non-trivial here


def test_mixed_schedule_rejects_bad_switches():
    with pytest.raises(ValueError, match="L2"):
        Mixed(L1=10e3, L2=20e3)


# ---------- Fig. 4 ----------------------------------------------------------------


def test_fig4_retrieval(fig4_result):
    s = tj.summary_to_json(fig4_result)
    assert s["status"] == "reached_final_length"
    # 'a little less than 1.5 orbits': the phase count gives 1.45 (notes sec. 6); allow
    # 1.30-1.50 for the Eq.-17 modulation and the continuity ramp
    assert 1.30 < s["orbits"] < 1.50
    # 'around 10,000 Ns': within 25 % (the paper's number is read off Fig. 4d)
    assert s["impulse_Ns"]["total"] == pytest.approx(10_000, rel=0.25)
    # tension stays finite: the floor 3 m_s w^2 L_T = 1.85 N holds within 10 %
    assert s["min_tension_below_3km_N"] == pytest.approx(1.85, rel=0.10)
    assert s["slack_length_m"] is None


def test_fig4_motions_decay(fig4_result):
    h = _h(fig4_result)
    end = h["L"] < 1e3
    assert np.abs(np.degrees(h["alpha_minus_pi"][end])).max() < 0.5
    assert np.abs(np.degrees(h["gamma"][end])).max() < 0.1
    for n in ("A1", "A2", "B2"):
        assert np.abs(h[n][end]).max() < 1e-4, n
    # B1 carries the static Coriolis bow -4k eta'/omega_1^2 of the uniform phase, which
    # shrinks with L; it must be decaying, not growing
    b1 = np.abs(h["B1"])
    assert b1[end].max() < 0.6 * b1[(h["L"] > 3e3) & (h["L"] < 5e3)].max()
    assert np.abs(h["C2"][end]).max() < 5e-5


def test_fig4_uses_less_impulse_than_thrusters_alone(fig4_result, fig2_result):
    # the paper's point: ~10,000 N s against ~50,000 N s with thrusters alone
    assert float(fig4_result.summary["impulse_total_Ns"]) < 0.5 * float(
        fig2_result.summary["impulse_total_Ns"]
    )


# ---------- Fig. 3 ----------------------------------------------------------------


def test_fig3_stops_on_slack_near_6km(fig3_result):
    s = tj.summary_to_json(fig3_result)
    assert s["status"] == "slack"  # the stop comes from the slack event
    # paper: 'when L is about 6 km, C1 becomes zero'; 'about' -> within 1.5 km
    assert s["slack_length_m"] == pytest.approx(6000.0, abs=1500.0)
    assert float(fig3_result.final_state[6]) == pytest.approx(0.0, abs=1e-9)


def test_fig3_rotations_decay_vibrations_grow(fig3_result):
    h = _h(fig3_result)
    on = h["L"] < 20e3
    late = h["L"] < 8e3
    # rotations approach zero once the thrusters fire
    assert (
        np.abs(np.degrees(h["alpha_minus_pi"][late])).max()
        < 0.5 * np.abs(np.degrees(h["alpha_minus_pi"][on])).max()
    )
    # transverse vibrations grow (no feedback): late peak exceeds the 20 km level
    amp = np.sqrt(h["A1"] ** 2 + h["A2"] ** 2)
    assert amp[late].max() > 2.0 * amp[on & (h["L"] > 15e3)].max()


# ---------- Eq. 18 from the start -------------------------------------------------


def test_eq18_from_start_rotations_stable(eq18_result):
    s = tj.summary_to_json(eq18_result)
    assert s["status"] == "reached_final_length"
    h = _h(eq18_result)
    late = h["L"] < 5e3
    assert np.abs(np.degrees(h["alpha_minus_pi"][late])).max() < 1.0
    assert np.abs(np.degrees(h["gamma"][late])).max() < 0.1
    assert s["max_abs_alpha_minus_pi_deg"] == pytest.approx(15.0, rel=1e-6)  # never grows


# ---------- measured state (Eqs. 19-20) -------------------------------------------


def test_fig4_succeeds_with_noisy_measurements(paper, fig4_result):
    from tether_jax.model import Control
    from tether_jax.model.measurements import SensorNoise

    # small sensor errors: 1e-5 rad on the bowing angles and rotations, 1 cm on the
    # range, 1e-4 per rad on the rate channels, plus a 2e-6 rad bias on the angles
    std = np.array([1e-5] * 4 + [0.01, 1e-5, 1e-5] + [1e-4] * 4 + [0.1, 1e-4, 1e-4])
    bias = np.array([2e-6] * 4 + [0.0, 2e-6, 2e-6] + [0.0] * 7)
    sc = tj.get_scenario("fig4")
    ctl = Control(
        gains=sc.control.gains,
        L_on=sc.control.L_on,
        measured=True,
        noise=SensorNoise(std, bias, seed=1),
    )
    noisy = tj.Scenario(
        name="fig4-noisy",
        q0=sc.q0,
        qd0=sc.qd0,
        schedule=sc.schedule,
        control=ctl,
        options=sc.options,
    )
    r = tj.summary_to_json(tj.simulate(paper, noisy))
    clean = tj.summary_to_json(fig4_result)
    assert r["status"] == "reached_final_length"
    assert r["impulse_Ns"]["total"] == pytest.approx(clean["impulse_Ns"]["total"], rel=0.05)
    assert r["min_tension_below_3km_N"] > 0.9 * clean["min_tension_below_3km_N"]


def test_positive_KB1_sign_goes_slack_early(paper):
    # docs/model.md "The sign of K_B1": the un-printed positive sign pumps B1 and the
    # tether goes slack within the first 15 km of retrieval (we measured 87.4 km)
    import equinox as eqx

    sc = tj.get_scenario("fig4")
    sc = eqx.tree_at(lambda s: s.schedule.law.K_B1, sc, 5e3 / 0.36)
    s = tj.summary_to_json(tj.simulate(paper, sc))
    assert s["status"] == "slack"
    assert s["slack_length_m"] > 85e3
