"""Parameter pytree: paper preset values, nondimensional groups, validation."""

import dataclasses
import math

import jax
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.model import nd_groups_at_length


def test_paper_preset_values(paper):
    # notes sec. 4: A = pi d^2/4 = 8.296e-8 m^2, rho_t = 6.554e-4 kg/m, EA = 15,762 N
    assert paper.tether_area == pytest.approx(8.296e-8, rel=1e-3)
    assert paper.rho_t == pytest.approx(6.554e-4, rel=1e-3)
    assert paper.EA == pytest.approx(15762.0, rel=1e-3)
    # orbit radius from Kepler with omega = 1.1e-3 rad/s: 6906 km
    assert paper.semi_major_axis == pytest.approx(6.906e6, rel=1e-3)


@pytest.mark.parametrize(
    "L, nu, omega_c, Omega",
    # notes sec. 4 frequency table (E = 190 GPa, rho = 7900 kg/m^3, omega = 1.1e-3)
    [
        (100e3, 0.3855, 27.7, 44.6),
        (20e3, 0.0771, 61.9, 222.9),
        (3e3, 0.0116, 159.8, 1486.0),
        (250.0, 9.64e-4, 553.6, 17833.0),
    ],
)
def test_nondimensional_groups(paper, L, nu, omega_c, Omega):
    g = nd_groups_at_length(paper, L)
    # the table is rounded to 3-4 significant figures: 5e-3 relative
    assert float(g["nu"]) == pytest.approx(nu, rel=5e-3)
    assert float(g["omega_c"]) == pytest.approx(omega_c, rel=5e-3)
    assert float(g["Omega"]) == pytest.approx(Omega, rel=5e-3)
    assert g["k"] == pytest.approx(math.sqrt(2) / math.pi)


@pytest.mark.parametrize(
    "field, value",
    [
        ("m_s", 0.0),
        ("m_s", -1.0),
        ("L_initial", -5.0),
        ("youngs_modulus", 0.0),
        ("tether_diameter", -1e-3),
        ("eccentricity", 1.0),
        ("eccentricity", -0.1),
        ("orbit_rate", float("nan")),
        ("drag_coefficient", float("inf")),
        ("L_final", 2e5),
    ],
)
def test_invalid_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        tj.Params(**{field: value})


def test_final_length_must_be_below_initial():
    with pytest.raises(ValueError, match="L_final"):
        tj.Params(L_initial=1000.0, L_final=1000.0)


def test_params_are_immutable_pytrees(paper):
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.m_s = 10.0
    leaves = jax.tree_util.tree_leaves(paper)
    assert len(leaves) == len(dataclasses.fields(paper))


def test_validation_skipped_under_tracing(paper):
    # a traced Params (inside jit/vmap) must not be validated (values unknown)
    f = jax.jit(lambda m: tj.Params(m_s=m).rho_t * 0 + m)
    assert float(f(170.0)) == 170.0
    batched = jax.vmap(lambda m: tj.Params(m_s=m).EA)(np.array([100.0, 200.0]))
    np.testing.assert_allclose(batched, paper.EA)
