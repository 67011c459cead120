"""The one place `ModelOptions.longitudinal` is read: `model_for`, and the model-agnostic
entry points that forward to the chosen `AbstractLongitudinalModel`."""

from __future__ import annotations

from ._full import FullModel
from ._longitudinal import AbstractLongitudinalModel
from ._options import LONGITUDINAL_MODELS, ModelOptions
from ._quasi_static import QuasiStaticModel
from ._system import System

MODELS: dict[str, AbstractLongitudinalModel] = {
    m.name: m for m in (FullModel(), QuasiStaticModel())
}


def register_model(model: AbstractLongitudinalModel) -> None:
    """Make `model` selectable as `ModelOptions(longitudinal=model.name)`.

    For a user's own treatment of the longitudinal modes, or an instrumented variant in a
    benchmark.  A model registered under an existing name replaces it.

    Args:
        model: the `AbstractLongitudinalModel` to register under `model.name`.

    Raises:
        TypeError: `model` is not an `AbstractLongitudinalModel`.
    """
    if not isinstance(model, AbstractLongitudinalModel):
        raise TypeError(f"expected an AbstractLongitudinalModel, got {type(model).__name__}")
    MODELS[model.name] = model
    if model.name not in LONGITUDINAL_MODELS:
        LONGITUDINAL_MODELS.append(model.name)


def model_for(options: ModelOptions) -> AbstractLongitudinalModel:
    """The longitudinal model `options.longitudinal` names.

    Args:
        options: the `ModelOptions` whose `longitudinal` is looked up.

    Returns:
        The registered `AbstractLongitudinalModel`.

    Raises:
        ValueError: an unknown name (also refused by `ModelOptions` itself).
    """
    try:
        return MODELS[options.longitudinal]
    except KeyError:
        raise ValueError(
            f"unknown longitudinal model {options.longitudinal!r}; known: {', '.join(MODELS)}"
        ) from None


def vector_field(theta, y, sys: System):
    """dy/dtheta for the nonlinear model (A1-A8) with control and drag.

    In diffrax's convention f(t, y, args).

    Args:
        theta: true anomaly [rad].
        y: the state (`_state.py`).
        sys: the `System`.

    Returns:
        dy/dtheta, shaped like y.
    """
    return model_for(sys.options).vector_field(theta, y, sys)


def vector_field_and_thrusts(theta, y, sys: System, implicit: bool = True):
    """The vector field and the applied thrusts.

    Args:
        theta: true anomaly [rad].
        y: the state (`_state.py`).
        sys: the `System`.
        implicit: differentiate the acceleration solve by the implicit function theorem
            (`_linalg.implicit_solution`; the default, and what `vector_field` does) or,
            with False, through the assembly of the mass matrix and the
            elimination (same numbers; kept as the reference for the tests and the
            gradient benchmark).

    Returns:
        (dy/dtheta, T): the vector field and the thrusts (3,) [N].
    """
    return model_for(sys.options).vector_field_and_thrusts(theta, y, sys, implicit)


def state_and_thrusts(sys: System, theta, y):
    """The coordinates, their rates and the thrusts at this state.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state (`_state.py`).

    Returns:
        (q, q', eta, swing, T), as `AbstractLongitudinalModel.state_and_thrusts`.
    """
    return model_for(sys.options).state_and_thrusts(sys, theta, y)


def physical_state(sys: System, theta, y):
    """The coordinates a user reads: `state_and_thrusts` without T.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state (`_state.py`).

    Returns:
        (q, q', eta, swing), as `AbstractLongitudinalModel.physical_state`.
    """
    return model_for(sys.options).physical_state(sys, theta, y)


def thrusts(sys: System, theta, y):
    """The applied thrusts after saturation and gating.

    In the quasi-static longitudinal model: their averages over the fast mode's phase.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state (`_state.py`).

    Returns:
        (T_alpha, T_gamma, T_c) (3,) [N].
    """
    return state_and_thrusts(sys, theta, y)[4]
