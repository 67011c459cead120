"""Physical parameters in SI units, the nondimensional groups of the paper, and validation.

Every public quantity here is SI (kg, m, s, rad, N, Pa).  The equations of motion
(A1-A8) are written in the paper's nondimensional form; the groups that carry the
scales are computed here:

    nu        = rho_t L / m_s                      (mass ratio)
    omega_c^2 = EA / (m_s L thetadot^2)            (longitudinal, subsatellite-dominated)
    Omega^2   = EA / (rho_t L^2 thetadot^2)        (= omega_c^2 / nu)
    k         = sqrt(2) / pi

with thetadot the instantaneous true-anomaly rate of the (Keplerian) shuttle orbit.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._validate import is_concrete

K_CONST = math.sqrt(2.0) / math.pi  # k = sqrt(2)/pi (nomenclature)


MU_EARTH = 3.986004418e14  # m^3/s^2 (WGS-84)


R_EARTH = 6.378137e6  # m, equatorial radius (WGS-84)


OMEGA_EARTH = 7.2921159e-5  # rad/s, sidereal rotation rate


class Params(eqx.Module):
    """Physical parameters of the shuttle-tether-subsatellite system (SI units).

    All fields are array leaves, so a batch of parameter sets is a `Params` whose
    leaves carry a leading batch axis (see `tether_jax.sweep`).

    Attributes:
        m_s: subsatellite mass [kg].
        drag_coefficient: C_D of the spherical subsatellite [-].
        projected_area: S of the subsatellite [m^2].
        tether_diameter: d [m].
        youngs_modulus: E [Pa].
        tether_density: material density [kg/m^3].
        tether_drag_coefficient: C_D of the tether cylinder [-].
        orbit_rate: mean motion omega [rad/s].
        eccentricity: e [-].
        inclination: i [rad] (default polar).
        L_initial: L_i [m].
        L_final: final length [m].
        thrust_limit: |T| per thruster [N].
        mu: gravitational parameter [m^3/s^2].
        earth_radius: [m].
        earth_rotation_rate: [rad/s].
        kv_retardation_time: Kelvin-Voigt retardation time [s], used only with
            `ModelOptions(kelvin_voigt=True)`; default loss factor 1e-3 at 1 Hz
            (docs/model.md, "Material damping").

    Raises:
        ValueError: at construction with concrete values, naming the first invalid field
            (`validate_params`).
    """

    m_s: float = 170.0  # subsatellite mass [kg]
    drag_coefficient: float = 2.2  # C_D of the spherical subsatellite [-]
    projected_area: float = 1.0  # S of the subsatellite [m^2]
    tether_diameter: float = 0.325e-3  # d [m]
    youngs_modulus: float = 190e9  # E [Pa]
    tether_density: float = 7900.0  # material density [kg/m^3]
    tether_drag_coefficient: float = 2.2  # C_D of the tether cylinder [-]
    orbit_rate: float = 1.1e-3  # mean motion omega [rad/s]
    eccentricity: float = 0.0  # e [-]
    inclination: float = math.pi / 2  # i [rad] (polar)
    L_initial: float = 100e3  # L_i [m]
    L_final: float = 250.0  # [m]
    thrust_limit: float = 5.0  # |T| per thruster [N]
    mu: float = MU_EARTH  # gravitational parameter [m^3/s^2]
    earth_radius: float = R_EARTH  # [m]
    earth_rotation_rate: float = OMEGA_EARTH  # [rad/s]
    # Kelvin-Voigt retardation time [s], used only with ModelOptions(kelvin_voigt=True):
    # loss factor 1e-3 at 1 Hz (docs/model.md, "Material damping")
    kv_retardation_time: float = 1e-3 / (2.0 * math.pi)

    def __check_init__(self):
        validate_params(self)

    # ---- derived quantities (pure, jit-safe) ---------------------------------
    @property
    def tether_area(self):
        """Cross-section A = pi d^2 / 4 [m^2]."""
        return jnp.pi * jnp.asarray(self.tether_diameter) ** 2 / 4.0

    @property
    def EA(self):
        """Axial stiffness EA [N]."""
        return jnp.asarray(self.youngs_modulus) * self.tether_area

    @property
    def rho_t(self):
        """Tether mass per unit length rho_t [kg/m]."""
        return jnp.asarray(self.tether_density) * self.tether_area

    @property
    def semi_major_axis(self):
        """Shuttle orbit semi-major axis from Kepler's third law [m]."""
        return (jnp.asarray(self.mu) / jnp.asarray(self.orbit_rate) ** 2) ** (1.0 / 3.0)

    @property
    def eta_final(self):
        """eta at the end of retrieval, ln(L_final / L_initial)."""
        return jnp.log(jnp.asarray(self.L_final) / jnp.asarray(self.L_initial))


_POSITIVE = (
    "m_s",
    "projected_area",
    "tether_diameter",
    "youngs_modulus",
    "tether_density",
    "orbit_rate",
    "L_initial",
    "L_final",
    "thrust_limit",
    "mu",
    "earth_radius",
)


_NON_NEGATIVE = (
    "drag_coefficient",
    "tether_drag_coefficient",
    "earth_rotation_rate",
    "kv_retardation_time",
)


def validate_params(p: Params) -> None:
    """Check every concrete field of `p`; traced values are skipped.

    Every field must be finite, the positive ones > 0, the non-negative ones >= 0,
    0 <= e < 1, 0 <= i <= pi and L_final < L_initial.

    Args:
        p: the `Params` to check.

    Raises:
        ValueError: naming the first invalid field.
    """
    for name in p.__dataclass_fields__:
        v = getattr(p, name)
        if not is_concrete(v):
            continue
        a = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Params.{name} must be finite, got {v!r}")
    checks = []
    for name in _POSITIVE:
        checks.append((name, lambda a: a > 0, "must be > 0"))
    for name in _NON_NEGATIVE:
        checks.append((name, lambda a: a >= 0, "must be >= 0"))
    checks.append(("eccentricity", lambda a: (a >= 0) & (a < 1), "must lie in [0, 1)"))
    checks.append(("inclination", lambda a: (a >= 0) & (a <= np.pi), "must lie in [0, pi] rad"))
    for name, ok, msg in checks:
        v = getattr(p, name)
        if is_concrete(v) and not np.all(ok(np.asarray(v, dtype=float))):
            raise ValueError(f"Params.{name} {msg}, got {v!r}")
    if is_concrete(p.L_final) and is_concrete(p.L_initial):
        if np.any(np.asarray(p.L_final, float) >= np.asarray(p.L_initial, float)):
            raise ValueError(
                f"Params.L_final must be < L_initial, got L_final={p.L_final!r}, "
                f"L_initial={p.L_initial!r}"
            )


def params_valid(p: Params):
    """The checks of `validate_params` as a jit-safe boolean.

    Every field finite, the positive ones > 0, the non-negative ones >= 0, 0 <= e < 1,
    0 <= i <= pi and L_final < L_initial.  Used inside the compiled solve, where values
    built with `eqx.tree_at` (which skips `__check_init__`) must give a status, not a
    hang.

    Args:
        p: the `Params` (concrete or traced; batched leaves are reduced with all).

    Returns:
        A boolean scalar array: True where every check passes.
    """
    v = {name: jnp.asarray(getattr(p, name)) for name in p.__dataclass_fields__}
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in v.values()]))
    for name in _POSITIVE:
        ok = ok & jnp.all(v[name] > 0)
    for name in _NON_NEGATIVE:
        ok = ok & jnp.all(v[name] >= 0)
    e, i = v["eccentricity"], v["inclination"]
    ok = ok & jnp.all((e >= 0) & (e < 1)) & jnp.all((i >= 0) & (i <= jnp.pi))
    return ok & jnp.all(v["L_final"] < v["L_initial"])


def retardation_time(loss_factor, frequency_hz):
    """Kelvin-Voigt retardation time with a given loss factor at a frequency.

    The loss factor is eta = omega tau.

    Args:
        loss_factor: the loss factor eta [-].
        frequency_hz: the frequency [Hz].

    Returns:
        tau [s].
    """
    return loss_factor / (2.0 * math.pi * frequency_hz)


def paper_params(**overrides) -> Params:
    """The paper's system (Fig. 2 section), with E and rho chosen as in docs/model.md.

    170 kg sphere of 1 m^2; stainless-steel tether of 0.325 mm diameter, E = 190 GPa,
    rho = 7900 kg/m^3 (these make the paper's initial C1 = 0.47e-2 and Fig. 4's
    C2 = -0.25e-3 the fixed-length equilibrium); circular polar orbit with
    omega = 1.1e-3 rad/s; retrieval 100 km -> 250 m; +-5 N thrusters.

    Args:
        **overrides: `Params` fields to change.

    Returns:
        The `Params`.

    Raises:
        ValueError: an override is invalid (`validate_params`).
    """
    return Params(**overrides)


class Orbit(eqx.Module):
    """Keplerian quantities at true anomaly theta (shuttle = system centre of mass).

    Attributes:
        thetadot: d theta / dt [rad/s].
        F: 2 e sin(theta) / (1 + e cos(theta)).
        G: 1 / (1 + e cos(theta))   (mu/R^3 = G thetadot^2).
        radius: shuttle orbit radius [m].
    """

    thetadot: jax.Array  # d theta / dt [rad/s]
    F: jax.Array  # 2 e sin(theta) / (1 + e cos(theta))
    G: jax.Array  # 1 / (1 + e cos(theta))   (mu/R^3 = G thetadot^2)
    radius: jax.Array  # shuttle orbit radius [m]


def orbit_at(p: Params, theta) -> Orbit:
    """Orbit state at true anomaly theta.

    Args:
        p: the `Params`.
        theta: true anomaly [rad], measured from perigee.

    Returns:
        The `Orbit`.
    """
    e = jnp.asarray(p.eccentricity)
    s, c = jnp.sin(theta), jnp.cos(theta)
    one_ec = 1.0 + e * c
    n = jnp.asarray(p.orbit_rate)
    thetadot = n * one_ec**2 / (1.0 - e**2) ** 1.5
    radius = p.semi_major_axis * (1.0 - e**2) / one_ec
    return Orbit(thetadot=thetadot, F=2.0 * e * s / one_ec, G=1.0 / one_ec, radius=radius)


class NDGroups(eqx.Module):
    """The nondimensional groups entering A1-A8 at one instant.

    Attributes:
        nu: rho_t L / m_s (mass ratio).
        omega_c2: omega_c^2 = EA / (m_s L thetadot^2).
        Omega2: Omega^2 = EA / (rho_t L^2 thetadot^2) = omega_c^2 / nu.
        F: 2 e sin(theta) / (1 + e cos(theta)).
        G: 1 / (1 + e cos(theta)).
    """

    nu: jax.Array
    omega_c2: jax.Array
    Omega2: jax.Array
    F: jax.Array
    G: jax.Array


def nd_groups(p: Params, L, thetadot, F=0.0, G=1.0) -> NDGroups:
    """nu, omega_c^2, Omega^2 (and F, G) at an unstretched length.

    Args:
        p: the `Params`.
        L: unstretched length [m].
        thetadot: true-anomaly rate [rad/s].
        F: the orbit's F (default 0, circular).
        G: the orbit's G (default 1, circular).

    Returns:
        The `NDGroups`.
    """
    nu = p.rho_t * L / p.m_s
    omega_c2 = p.EA / (p.m_s * L * thetadot**2)
    return NDGroups(
        nu=nu,
        omega_c2=omega_c2,
        Omega2=omega_c2 / nu,
        F=jnp.asarray(F, dtype=jnp.result_type(float)),
        G=jnp.asarray(G, dtype=jnp.result_type(float)),
    )


def nd_groups_at_length(p: Params, L) -> dict:
    """Nondimensional groups at a length for a circular orbit (thetadot = omega).

    Args:
        p: the `Params`.
        L: unstretched length [m].

    Returns:
        A dict with `nu`, `omega_c`, `Omega`, `k` (all per radian of orbit).
    """
    g = nd_groups(p, jnp.asarray(L, dtype=float), jnp.asarray(p.orbit_rate))
    return {
        "nu": g.nu,
        "omega_c": jnp.sqrt(g.omega_c2),
        "Omega": jnp.sqrt(g.Omega2),
        "k": K_CONST,
    }


def force_scale(p: Params, L, thetadot):
    """The unit of the nondimensional thrusts (Eq. 9).

    Args:
        p: the `Params`.
        L: unstretched length [m].
        thetadot: true-anomaly rate [rad/s].

    Returns:
        m_s L thetadot^2 [N].
    """
    return p.m_s * L * thetadot**2
