"""The paper's stability region of the gains along the nominal retrieval, and the
projection of tuned values back into it."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..model import K_CONST, Params, Scenario, orbit_at
from ._tunables import Tunables

# diagonal-damping conditions (docs/model.md, `linear.closed_loop`): K > bound
STABILITY_BOUNDS = {
    "K_gamma": 2.0,
    "K_alpha": 2.0,
    "K_A1": 3.0 / K_CONST,
    "K_B1": 3.0 / K_CONST,
    "K_A2": 6.0 / K_CONST,
    "K_B2": 6.0 / K_CONST,
}


@dataclasses.dataclass(frozen=True)
class StabilityRegion:
    """The paper's gain conditions along the nominal retrieval, where the thrusters fire.

    On a grid of lengths L in [L_final, min(L_initial, L_on)] with the nominal eta'(L)
    (the schedule at the undisturbed state) and nu(L), omega_c(L): each bounded gain must
    satisfy K(nu, eta') >= (1 + margin) bound (K_gamma, K_alpha > 2, K_A1, K_B1 > 3/k,
    K_A2, K_B2 > 6/k; gains at gamma = 0) and K_c omega_c + 2 eta' >= margin omega_c
    at every grid point.  K_0 (a feed-forward bias) has no condition.  Build with
    `StabilityRegion.along`.

    Attributes:
        L: the grid of lengths [m].
        nu: nu(L).
        eta_p: the nominal eta'(L).
        omega_c: omega_c(L).
        margin: the relative margin of the conditions.
    """

    L: np.ndarray
    nu: np.ndarray
    eta_p: np.ndarray
    omega_c: np.ndarray
    margin: float = 1e-3

    @classmethod
    def along(
        cls, params: Params, scenario: Scenario, *, margin: float = 1e-3, n: int = 257
    ) -> StabilityRegion:
        """The region along a scenario's nominal retrieval.

        Args:
            params: the `Params` (unbatched).
            scenario: the `Scenario` (unbatched).
            margin: the relative margin of the conditions.
            n: the number of grid lengths (geometric spacing).

        Returns:
            The `StabilityRegion`.
        """
        p = jax.tree.map(lambda a: float(np.asarray(a)), params)
        L_hi = min(float(p.L_initial), float(np.asarray(scenario.control.L_on)))
        L = np.geomspace(float(p.L_final), max(L_hi, float(p.L_final)), n)
        thetadot = float(orbit_at(p, 0.0).thetadot)
        nu = np.asarray(p.rho_t) * L / p.m_s
        omega_c2 = np.asarray(p.EA) / (p.m_s * L * thetadot**2)
        eta = np.log(L / p.L_initial)

        def eta_prime(eta_i, c1s):
            q = jnp.zeros(8).at[0].set(jnp.pi).at[6].set(c1s)
            return scenario.schedule.eta_prime(p, 0.0, q, jnp.zeros(8), eta_i)

        eta_p = np.asarray(jax.vmap(eta_prime)(jnp.asarray(eta), jnp.asarray(3.0 / omega_c2)))
        return cls(L=L, nu=nu, eta_p=eta_p, omega_c=np.sqrt(omega_c2), margin=margin)

    def gain_values(self, gain) -> np.ndarray:
        """A gain's values over the grid.

        Args:
            gain: a `Gain`.

        Returns:
            K(nu(L), eta'(L)) at gamma = 0, shaped like `L`.
        """
        return np.asarray(
            jax.vmap(lambda nu, e: gain(nu, e, 0.0))(jnp.asarray(self.nu), jnp.asarray(self.eta_p))
        )

    def deficits(self, gains) -> dict[str, float]:
        """Per condition, how far the gains are below it (<= 0: satisfied).

        Args:
            gains: the `Gains`.

        Returns:
            {name: deficit}: the bounded gains in units of K, "K_c" in units of K_c.
        """
        out = {}
        for name, bound in STABILITY_BOUNDS.items():
            out[name] = float(
                (1.0 + self.margin) * bound - np.min(self.gain_values(getattr(gains, name)))
            )
        need = np.max((-2.0 * self.eta_p + self.margin * self.omega_c) / self.omega_c)
        out["K_c"] = float(need - float(np.asarray(gains.K_c)))
        return out

    def violations(self, gains) -> list[str]:
        """The conditions the gains violate, in words.

        Args:
            gains: the `Gains`.

        Returns:
            One message per violated condition (empty: all satisfied).
        """
        msgs = []
        for name, d in self.deficits(gains).items():
            if d > 0:
                if name == "K_c":
                    msgs.append(
                        f"K_c = {float(np.asarray(gains.K_c)):.4g} violates "
                        f"K_c omega_c + 2 eta' > 0 (needs K_c >= "
                        f"{float(np.asarray(gains.K_c)) + d:.4g})"
                    )
                else:
                    bound = STABILITY_BOUNDS[name]
                    msgs.append(
                        f"{name} falls to {(1 + self.margin) * bound - d:.4g} "
                        f"<= {bound:.4g} along the retrieval"
                    )
        return msgs


def _nominal(base):
    """(params, scenario) of the first member of a (possibly batched) numpy tree."""
    return jax.tree.map(lambda a: a[0] if isinstance(a, np.ndarray) and a.ndim else a, base)


def _boxes(name: str, p: Params, values: Mapping[str, float]) -> tuple[float, float]:
    """Bounds [lo, hi] of a non-gain tunable (SI), given the current values."""
    L_i, L_f = float(np.asarray(p.L_initial)), float(np.asarray(p.L_final))
    if name.endswith("c_tilde"):
        return -2.0, -0.05
    if name == "gains.L_T":
        return 0.0, L_i
    if name == "control.L_on":
        return L_f, 1e12
    if name == "schedule.L1":
        return values.get("schedule.L2", L_f) + 1e3, 0.95 * L_i
    if name == "schedule.L2":
        return 2.0 * L_f, values.get("schedule.L1", L_i) - 1e3
    if name.endswith(("K_alpha", "K_gamma", "K_c_coeff")) and name.startswith("schedule"):
        return 0.0, math.inf
    return -math.inf, math.inf


def project(values, tset: Tunables, base, *, margin: float = 1e-3) -> np.ndarray:
    """Values moved back into the feasible set.

    Every tuned field but the gains (schedule parameters, L_T, L_on) is clipped to its
    box; then every bounded gain below the stability region is raised by its deficit
    through its tuned const term (or its 1/(-eta') term, or K_c itself), on the region
    along the nominal retrieval with the current schedule.

    Args:
        values: (n_tuned,) values (SI).
        tset: the `Tunables`.
        base: (params, scenario), possibly batched (its first member is used).
        margin: the relative margin of the conditions.

    Returns:
        The projected values (numpy, SI).
    """
    v = np.array(values, dtype=np.float64)
    params0, scenario0 = _nominal(base)
    current = dict(zip(tset.names, v.tolist(), strict=True))
    for i, name in enumerate(tset.names):
        if not name.startswith("gains.K"):
            lo, hi = _boxes(name, params0, current)
            v[i] = min(max(v[i], lo), hi)
            current[name] = v[i]
    params, scenario = tset.apply(jnp.asarray(v), (params0, scenario0))
    region = StabilityRegion.along(params, scenario, margin=margin)
    index = {n: i for i, n in enumerate(tset.names)}
    for gain, d in region.deficits(scenario.control.gains).items():
        if d <= 0:
            continue
        if gain == "K_c" and "gains.K_c" in index:
            v[index["gains.K_c"]] += d
        elif f"gains.{gain}.const" in index:
            v[index[f"gains.{gain}.const"]] += d
        elif f"gains.{gain}.per_inv_eta" in index:
            v[index[f"gains.{gain}.per_inv_eta"]] += d * float(np.max(-region.eta_p))
    return v


def check_stability(params: Params, scenario: Scenario, *, margin: float = 1e-3) -> None:
    """Check the scenario's gains against the paper's stability region.

    Args:
        params: the `Params` (of a batch, the first member is used).
        scenario: the `Scenario` (likewise).
        margin: the relative margin of the conditions.

    Raises:
        ValueError: listing every gain condition the gains violate.
    """
    region = StabilityRegion.along(
        _nominal((params, scenario))[0], _nominal((params, scenario))[1], margin=margin
    )
    bad = region.violations(scenario.control.gains)
    if bad:
        raise ValueError(
            "gains outside the paper's stability region (L in "
            f"[{region.L[0]:.0f}, {region.L[-1]:.0f}] m): " + "; ".join(bad)
        )
