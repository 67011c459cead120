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
    """Make `model` selectable as `ModelOptions(longitudinal=model.name)` (a user's own
    treatment of the longitudinal modes, or an instrumented variant in a benchmark)."""
    if not isinstance(model, AbstractLongitudinalModel):
        raise TypeError(f"expected an AbstractLongitudinalModel, got {type(model).__name__}")
    MODELS[model.name] = model
    if model.name not in LONGITUDINAL_MODELS:
        LONGITUDINAL_MODELS.append(model.name)


def model_for(options: ModelOptions) -> AbstractLongitudinalModel:
    """The longitudinal model `options.longitudinal` names.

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
    """dy/dtheta for the nonlinear model (A1-A8) with control and drag, in diffrax's
    convention f(t, y, args): theta [rad], y the state (`_state.py`), sys a `System`."""
    return model_for(sys.options).vector_field(theta, y, sys)


def vector_field_and_thrusts(theta, y, sys: System, implicit: bool = True):
    """(dy/dtheta, T [N]): the vector field and the applied thrusts.

    implicit: differentiate the acceleration solve by the implicit function theorem
    (`_linalg.implicit_solution`; the default, and what `vector_field` does) or, with
    False, through the forward-mode assembly of the mass matrix and the elimination
    (same numbers; kept as the reference for the tests and the gradient benchmark)."""
    return model_for(sys.options).vector_field_and_thrusts(theta, y, sys, implicit)


def state_and_thrusts(sys: System, theta, y):
    """(q, q', eta, swing, T) at this state (`AbstractLongitudinalModel.state_and_thrusts`)."""
    return model_for(sys.options).state_and_thrusts(sys, theta, y)


def physical_state(sys: System, theta, y):
    """(q, q', eta, swing): the coordinates a user reads (`state_and_thrusts` without T)."""
    return model_for(sys.options).physical_state(sys, theta, y)


def thrusts(sys: System, theta, y):
    """Applied thrusts (T_alpha, T_gamma, T_c) [N] after saturation and gating.

    In the quasi-static longitudinal model: their averages over the fast mode's phase."""
    return state_and_thrusts(sys, theta, y)[4]
