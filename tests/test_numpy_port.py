"""benchmarks/numpy_port.py (the scipy baseline of benchmarks/throughput.py) equals the JAX
vector field to rounding, for Fig. 2 and Fig. 4, at random states over the whole
retrieval: every branch of the Mixed schedule (Eq. 17, the smoothstep ramp, exponential,
uniform), thrusters off / on / saturated, and an eccentric orbit (F, G != 0, 1)."""

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.model import System, initial_state, thrusts, vector_field

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("numpy_port", ROOT / "benchmarks/numpy_port.py")
numpy_port = importlib.util.module_from_spec(_spec)
sys.modules["numpy_port"] = numpy_port  # dataclasses look their module up
_spec.loader.exec_module(numpy_port)

# lengths [m] covering Mixed's regions: Eq. 17 (> 22 km), the ramp (20-22 km), the
# exponential stretch (10-20 km), uniform (< 10 km), the tension floor (< 3 km)
LENGTHS = (95e3, 40e3, 21.7e3, 20.4e3, 20.02e3, 18e3, 12e3, 9.5e3, 4e3, 2.5e3, 800.0, 250.0)


def _states(sc, seed, scale=1.0):
    """Random (theta, y) near the scenario's initial state, one per length."""
    rng = np.random.default_rng(seed)
    y0 = np.asarray(initial_state(sc.q0))
    out = []
    for L in LENGTHS:
        y = y0.copy()
        y[:8] += scale * rng.normal(size=8) * np.array([0.1, 0.05] + [1e-4] * 6)
        y[8:16] = scale * rng.normal(size=8) * np.array([0.1, 0.05] + [1e-3] * 6)
        y[16] = np.log(L / 100e3)
        y[17:] = rng.uniform(0.0, 100.0, size=4)  # t and impulses do not enter
        out.append((float(rng.uniform(0.0, 20.0)), y))
    return out


CASES = [
    ("fig2", {}, 0),
    ("fig4", {}, 1),
    ("fig2", {"eccentricity": 0.05}, 2),
    ("fig4", {"eccentricity": 0.05, "m_s": 150.0}, 3),
    ("fig4", {}, 4),  # larger rates: saturation
]


@pytest.fixture(scope="module")
def jitted():
    return jax.jit(vector_field), jax.jit(thrusts)


@pytest.mark.parametrize("name, overrides, seed", CASES)
def test_port_matches_jax_vector_field(jitted, name, overrides, seed):
    f, thrust_fn = jitted
    params = tj.paper_params(**overrides)
    sc = tj.get_scenario(name)
    sys_ = System(params, sc.control, sc.schedule, sc.options)
    port = numpy_port.NumpyVectorField.from_tether(params, sc)
    n_saturated = 0
    for theta, y in _states(sc, seed, scale=5.0 if seed == 4 else 1.0):
        ref = np.asarray(f(theta, jnp.asarray(y), sys_))
        got = port(theta, y)
        assert got.shape == ref.shape == (21,)
        # componentwise 1e-12 (seen: <= 6e-13, on a q'' entry 1e-6 of the largest, where
        # the elimination cancels); the atol floor is 1e-15 of the largest entry
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15 * np.abs(ref).max())
        T = np.asarray(thrust_fn(sys_, theta, jnp.asarray(y)))
        n_saturated += int(np.any(np.abs(T) >= params.thrust_limit))
    if seed == 4:
        assert n_saturated > 0, "the saturated branch was not exercised"


def test_eta_second_derivative_matches_jvp():
    """The hand-derived eta'' of the Mixed schedule (Eq. 17 with the smoothstep ramp)
    equals the jvp of eta' along the trajectory, for q'' = random."""
    params = tj.paper_params(eccentricity=0.05)
    sc = tj.get_scenario("fig4")
    s = numpy_port.Schedule.from_tether(sc.schedule)
    P = numpy_port.PhysParams.from_tether(params)
    rng = np.random.default_rng(7)
    for theta, y in _states(sc, 5):
        q, qd, eta = jnp.asarray(y[:8]), jnp.asarray(y[8:16]), jnp.asarray(y[16])
        qdd = jnp.asarray(rng.normal(size=8))
        ep = sc.schedule.eta_prime(params, theta, q, qd, eta)
        fn = lambda th, a, b, e: sc.schedule.eta_prime(params, th, a, b, e)  # noqa: E731
        _, epp = jax.jvp(fn, (jnp.asarray(theta), q, qd, eta), (jnp.ones(()), qd, qdd, ep))
        L = P.L_initial * np.exp(y[16])
        thetadot, F, _, _ = numpy_port.orbit_at(P, theta)
        ep_np, (e0, g_al, g_ga) = numpy_port.eta_prime(
            s, P, L, thetadot, F, y[:8].tolist(), y[8:16].tolist()
        )
        assert ep_np == pytest.approx(float(ep), rel=1e-14, abs=1e-16)
        epp_np = e0 + g_al * float(qdd[0]) + g_ga * float(qdd[1])
        assert epp_np == pytest.approx(float(epp), rel=1e-11, abs=1e-14)


def test_non_default_options_are_refused():
    sc = tj.get_scenario("fig2", options=tj.ModelOptions(tether_drag=True))
    with pytest.raises(NotImplementedError, match="ModelOptions"):
        numpy_port.NumpyVectorField.from_tether(tj.paper_params(), sc)
    # slack_criterion only moves the event, not the vector field: accepted
    fig3 = tj.get_scenario("fig3")  # slack_criterion="c1"
    numpy_port.NumpyVectorField.from_tether(tj.paper_params(), fig3)
