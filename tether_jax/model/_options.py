"""Structural model options: which reading of the paper's printed equations to use.

Every field but `quasi_static_ratio` is static (it changes the traced program, not a
number).  The default
is the corrected model documented in docs/model.md; `ModelOptions.printed()` selects
the equations exactly as the OCR copy prints them (where it is legible).
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from ._validate import is_concrete

# the names of the longitudinal models (`_dispatch.MODELS` registers one implementation per
# name; `register_model` adds a user's)
LONGITUDINAL_MODELS: list[str] = ["full", "quasi_static"]

# the values of ModelOptions.slack_criterion
SLACK_CRITERIA = ("end_strain", "c1", "linear")


class ModelOptions(eqx.Module):
    """Selects corrected or printed forms of the ambiguous coefficients of A2-A8.

    The defaults are the corrected model; docs/model.md, "Errata", documents each field.

    Attributes:
        coupling_83_times_eta: A3-A6 and Eqs. 11/12/14 A1'<->A2' coupling is
            +-(8/3) eta' (True) or the printed constant +-8/3 (False).
        energy_consistent_c2_stiffness: -40/(3 pi^2) C2 A2 in A3/A5 and
            -10/(3 pi^2) C2 A1 in A4/A6 (True), or the printed -20/(9 pi^2), -5/(9 pi^2).
        a4_a6_eta_coefficient: 3 (derived) or 4 (printed) in the
            (1+alpha')(... + n eta' s gamma) B2 / A2 term of A4 / A6.
        a5_cubic_b1b2sq: include the 6 B1 B2^2 cubic in A5 (missing in print).
        a8_length_constant: 1/4 (derived) or 1/2 (printed) multiplying
            (eta'' + eta'^2 - F eta') in A8.
        a2_gravity_elastic: delta_G of the A2 reconstruction (0 follows the pattern of
            the printed A1, which omits gravity x elastic products).
        slack_criterion: "end_strain" (min of the two end strains including the
            transverse part; default), "c1" (C1 <= 0, the paper's literal Fig. 3 stop:
            "C1 becomes zero"), or "linear" (min(C1, C1 + 3 C2) <= 0, the linear part
            of the strain only).
        tether_drag: include aerodynamic drag on the tether (off in the paper).
        kelvin_voigt: Kelvin-Voigt material damping of the tether, sigma = E (eps +
            tau eps_dot) with tau = `Params.kv_retardation_time` (off in the paper).
        longitudinal: "full" integrates C2 (resolving its ~3.24 Omega oscillation, the
            stiff mode); "quasi_static" slaves C2 to its quasi-static value and carries
            the fast mode's oscillation by its adiabatic action (`model/_quasi_static.py`,
            docs/model.md "Quasi-static C2").
        quasi_static_ratio: with longitudinal="quasi_static", the full model runs until
            omega_fast / omega_slow of the longitudinal block reaches this ratio (the
            length at which the default 15 is reached in Fig. 2 is in docs/model.md,
            "Quasi-static C2"), then the reduced model takes over; 0 = reduced from the
            start.  The ratio is the safety rule of the reduction.  An array leaf:
            changing it does not recompile.

    Raises:
        ValueError: a4_a6_eta_coefficient is not 3 or 4, a8_length_constant not 0.25 or
            0.5, slack_criterion or longitudinal not one of the names above (or a
            registered model), or a concrete quasi_static_ratio < 0.
    """

    coupling_83_times_eta: bool = eqx.field(static=True, default=True)
    energy_consistent_c2_stiffness: bool = eqx.field(static=True, default=True)
    a4_a6_eta_coefficient: int = eqx.field(static=True, default=3)
    a5_cubic_b1b2sq: bool = eqx.field(static=True, default=True)
    a8_length_constant: float = eqx.field(static=True, default=0.25)
    a2_gravity_elastic: bool = eqx.field(static=True, default=False)
    slack_criterion: str = eqx.field(static=True, default="end_strain")
    tether_drag: bool = eqx.field(static=True, default=False)
    kelvin_voigt: bool = eqx.field(static=True, default=False)
    longitudinal: str = eqx.field(static=True, default="full")
    quasi_static_ratio: float = 15.0  # an array leaf: changing it does not recompile

    def __check_init__(self):
        if self.a4_a6_eta_coefficient not in (3, 4):
            raise ValueError("ModelOptions.a4_a6_eta_coefficient must be 3 or 4")
        if self.a8_length_constant not in (0.25, 0.5):
            raise ValueError("ModelOptions.a8_length_constant must be 0.25 or 0.5")
        if self.slack_criterion not in SLACK_CRITERIA:
            raise ValueError("ModelOptions.slack_criterion must be 'end_strain', 'c1' or 'linear'")

        if self.longitudinal not in LONGITUDINAL_MODELS:
            raise ValueError(
                f"ModelOptions.longitudinal must be one of {', '.join(LONGITUDINAL_MODELS)}, "
                f"got {self.longitudinal!r}"
            )
        r = self.quasi_static_ratio
        if is_concrete(r) and not np.all(np.asarray(r, float) >= 0):
            raise ValueError("ModelOptions.quasi_static_ratio must be >= 0")

    @classmethod
    def printed(cls, **overrides) -> ModelOptions:
        """The equations as printed in the paper (OCR copy), where legible.

        Args:
            **overrides: fields to set on top of the printed forms.

        Returns:
            The `ModelOptions` of the printed equations.
        """
        kw = dict(
            coupling_83_times_eta=False,
            energy_consistent_c2_stiffness=False,
            a4_a6_eta_coefficient=4,
            a5_cubic_b1b2sq=False,
            a8_length_constant=0.5,
            a2_gravity_elastic=False,
        )
        kw.update(overrides)
        return cls(**kw)
