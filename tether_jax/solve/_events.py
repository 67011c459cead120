"""Terminal events of a retrieval, built in one place for `simulate` and the tuning's
differentiable solve: the final length, slack, and the hand-over of the two-phase
quasi-static solve.  Their times are located by Newton's method with the tolerances of
the scenario's longitudinal model (`AbstractLongitudinalModel.event_root_tol`)."""

from __future__ import annotations

import diffrax
import optimistix as optx

from ..model import ETA, N_STATE, model_for, slack_measure


def make_event(conditions, root_tol) -> diffrax.Event:
    """A diffrax `Event` whose time is found by Newton's method.

    Args:
        conditions: one cond_fn(t, y, args, **kw), or a tuple of them (the first to fire
            wins).
        root_tol: (rtol, atol) [rad] of the Newton root find.

    Returns:
        The `diffrax.Event`.
    """
    rtol, atol = root_tol
    return diffrax.Event(cond_fn=conditions, root_finder=optx.Newton(rtol=rtol, atol=atol))


def root_tol_for(options):
    """The tolerances of the event time for the scenario's longitudinal model.

    Args:
        options: the scenario's `ModelOptions`.

    Returns:
        (rtol, atol) [rad] (`AbstractLongitudinalModel.event_root_tol`).

    Raises:
        ValueError: an unknown longitudinal model (`model_for`).
    """
    return model_for(options).event_root_tol


def retrieval_events(eta_final, root_tol, handover=None) -> diffrax.Event:
    """The terminal events of a retrieval: final length reached, slack, and hand-over.

    On the state of `simulate` (the physical state, then the running monitors; args a
    `System`).

    Args:
        eta_final: the eta at which the final length is reached (eta = eta_final).
        root_tol: (rtol, atol) [rad] of the event time.
        handover: None, or (model, ratio): also the hand-over of the first phase of a
            two-phase model, when `model.handover_measure` reaches `ratio`.

    Returns:
        The `diffrax.Event` (conditions: reached, slack (`model.slack_measure`) and,
        with `handover`, the switch).
    """

    def reached(t, y, args, **kw):
        return y[ETA] - eta_final

    def slack(t, y, args, **kw):
        return slack_measure(args, t, y[:N_STATE])

    conds = (reached, slack)
    if handover is not None:
        model, ratio = handover

        def switch(t, y, args, **kw):
            return model.handover_measure(args, t, y) - ratio

        conds = conds + (switch,)
    return make_event(conds, root_tol)
