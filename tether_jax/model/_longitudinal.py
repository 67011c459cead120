"""The interface of a longitudinal model: what the solve, the monitors, the events and the
tuning need from the treatment of the tether's stretching (docs/model.md, "Quasi-static
C2").

Two implementations: `FullModel` (`_full.py`: C1 and C2 integrated, the stiff C2 mode
resolved) and `QuasiStaticModel` (`_quasi_static.py`: C2 slaved, its fast oscillation
carried by an adiabatic action).  `ModelOptions.longitudinal` names one; `model_for`
(`_dispatch.py`) is the one place the name is read.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx


class AbstractLongitudinalModel(eqx.Module):
    """A treatment of the longitudinal modes, as methods on a stateless module.

    Attributes:
        name: the `ModelOptions.longitudinal` value that selects it.
        resolves_fast_mode: its state oscillates with the stiff C2 mode, so running
            extrema must sample inside each step (the monitors' dense-output points).
        two_phase: `simulate` runs the full model first and hands over to this one once
            the fast mode is well separated (`handover_measure`, then `initial_state` on
            the hand-over state).
        event_root_tol: (rtol, atol) [rad] of the Newton root find that locates the
            terminal events (final length, slack) in time.
    """

    name: ClassVar[str]
    resolves_fast_mode: ClassVar[bool]
    two_phase: ClassVar[bool]
    event_root_tol: ClassVar[tuple[float, float]]

    @abc.abstractmethod
    def vector_field(self, theta, y, sys):
        """The vector field at true anomaly theta.

        Args:
            theta: true anomaly [rad].
            y: this model's state.
            sys: the `System`.

        Returns:
            dy/dtheta (N_STATE,).
        """

    @abc.abstractmethod
    def vector_field_and_thrusts(self, theta, y, sys, implicit: bool = True):
        """The vector field and the thrusts it applied.

        Args:
            theta: true anomaly [rad].
            y: this model's state.
            sys: the `System`.
            implicit: differentiate the acceleration solve by the implicit function
                theorem (True) or through the assembly and the elimination (False).

        Returns:
            (dy/dtheta, T): the vector field and the thrusts (3,) [N].
        """

    @abc.abstractmethod
    def state_and_thrusts(self, sys, theta, y):
        """The coordinates a user reads, their rates, eta, the fast swing and the thrusts.

        Args:
            sys: the `System`.
            theta: true anomaly [rad].
            y: this model's state.

        Returns:
            (q, q', eta, swing, T): the coordinates a user reads (8,), their rates (8,),
            eta, the amplitude of the fast longitudinal strain oscillation at the shuttle
            and subsatellite ends (2,) (0 where the state resolves it) and the thrusts
            (3,) [N].
        """

    @abc.abstractmethod
    def physical_state(self, sys, theta, y):
        """`state_and_thrusts` without the thrusts.

        Args:
            sys: the `System`.
            theta: true anomaly [rad].
            y: this model's state.

        Returns:
            (q, q', eta, swing) of `state_and_thrusts`.
        """

    @abc.abstractmethod
    def smooth_impulse_rates(self, theta, y, sys, delta, implicit: bool = True):
        """The vector field and the impulse rates, with |T| smoothed (for gradients).

        |T| is smoothed to sqrt(T^2 + delta^2) - delta where the model integrates |T|
        exactly.

        Args:
            theta: true anomaly [rad].
            y: this model's state.
            sys: the `System`.
            delta: the smoothing width [N].
            implicit: as in `vector_field_and_thrusts`.

        Returns:
            (dy/dtheta, d(impulse)/dtheta (3,) [N s/rad]).
        """

    def initial_state(self, sys, y0, theta=0.0):
        """The state this model integrates from a full-model state y0.

        Args:
            sys: the `System`.
            y0: a full-model state.
            theta: true anomaly [rad] of y0.

        Returns:
            This model's state (default: y0 itself).
        """
        return y0

    def handover_measure(self, sys, theta, y):
        """The quantity compared with `ModelOptions.quasi_static_ratio` (two-phase models).

        It decides the hand-over from the full model, evaluated on the full model's state.

        Args:
            sys: the `System`.
            theta: true anomaly [rad].
            y: the full model's state.

        Returns:
            The hand-over measure (nondimensional).

        Raises:
            NotImplementedError: the model is not a two-phase model (the default).
        """
        raise NotImplementedError(f"the {self.name} model is not a two-phase model")
