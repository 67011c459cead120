"""The paper's Fig. 2 (thrusters alone, exponential retrieval 100 km -> 250 m).

Paper (Numerical Results for Thruster Control): retrieval 'approximately 4.2 h';
'all the motions are well controlled'; 'all the state variables are maintained at
practically zero beyond L = 5 km'; tension below 3 km 'very low but nonzero levels
(approximately 2 N)'; total impulse printed as 500,000 N s, read as 50,000 N s
(docs/reproduction.md explains both the reading and why ours is lower).
"""

import numpy as np
import pytest

OMEGA, M_S, L_T = 1.1e-3, 170.0, 3000.0


def _h(result):
    h = {k: np.asarray(v) for k, v in result.history.items()}
    keep = np.isfinite(h["t"])
    return {k: v[keep] for k, v in h.items()}


def test_status_and_retrieval_time(fig2_summary):
    assert fig2_summary["status"] == "reached_final_length"
    assert fig2_summary["slack_length_m"] is None
    # exact for exponential retrieval: ln(400) / (0.36 * 1.1e-3) s = 4.203 h;
    # the paper's 'approximately 4.2 h' -> 1 % tolerance
    assert fig2_summary["retrieval_time_s"] / 3600 == pytest.approx(4.2, rel=0.01)


def test_motions_well_controlled_below_5km(fig2_result):
    h = _h(fig2_result)
    late = h["L"] < 5e3
    # 'practically zero': below 0.1 deg of pitch, 0.01 deg of roll, transverse < 1e-3
    assert np.abs(np.degrees(h["alpha_minus_pi"][late])).max() < 0.1
    assert np.abs(np.degrees(h["gamma"][late])).max() < 0.01
    for n in ("A1", "A2", "B1", "B2"):
        assert np.abs(h[n][late]).max() < 1e-3, n
    # and the initial 15 deg / 1 deg never grow (peaks are the initial values)
    assert fig2_result.summary["max_abs_alpha_minus_pi_rad"] == pytest.approx(
        np.radians(15.0), rel=1e-6
    )
    assert fig2_result.summary["max_abs_gamma_rad"] == pytest.approx(np.radians(1.0), rel=1e-6)


def test_tension_floor_below_3km(fig2_result, fig2_summary):
    h = _h(fig2_result)
    floor = h["L"] < L_T
    T = 0.5 * (h["tension_shuttle"][floor] + h["tension_subsatellite"][floor])
    # steady state of Eq. 11c with Eq. 16: T -> 3 m_s w^2 L_T - m_s L w^2 c~^2 (notes sec. 6)
    expected = 3 * M_S * OMEGA**2 * L_T  # 1.85 N, the paper's 'approximately 2 N'
    assert np.mean(T) == pytest.approx(expected, rel=0.05)
    # 'very low but nonzero': the C2 oscillation swings it, but it never reaches zero
    assert 0.0 < fig2_summary["min_tension_below_3km_N"] < expected


def test_impulse(fig2_result, fig2_summary):
    imp = fig2_summary["impulse_Ns"]
    t = fig2_summary["retrieval_time_s"]
    # hard bound: three thrusters at most 5 N each for the whole retrieval
    assert imp["total"] <= 15.0 * t
    assert imp["total"] == pytest.approx(imp["alpha"] + imp["gamma"] + imp["c"], rel=1e-12)
    # the paper: 'T_alpha works hard at the beginning, consuming more than T_c'
    assert imp["alpha"] > imp["c"] > imp["gamma"]
    # independent quasi-static estimate (notes sec. 6): T_alpha saturated above 31.8 km,
    # (2+nu)|c~| m_s w^2 L below, plus the floor thrust below 3 km: ~33,000 N s; the
    # paper reads ~50,000 N s off its Fig. 2d.  Ours must sit between those, within 20 %
    assert 0.8 * 33_000 < imp["total"] < 1.2 * 50_000
    # the floor thrust T_c = 3 m_s w^2 (L_T - L) on average below 3 km integrates to
    # m_s w^2 * 3 * int (L_T - L) dt with L = L_T exp(c t): compare within 10 %
    c = -0.36 * OMEGA
    t_f = np.log(250.0 / L_T) / c
    floor_impulse = 3 * M_S * OMEGA**2 * (L_T * t_f - L_T * (np.exp(c * t_f) - 1) / c)
    h = _h(fig2_result)
    below = h["L"] < L_T
    y, t = np.abs(h["T_c"][below]), h["t"][below]
    Tc_impulse = float(np.trapezoid(y, t))  # NumPy >= 2 (the lower bound is 2.0.2)
    assert Tc_impulse == pytest.approx(floor_impulse, rel=0.10)
