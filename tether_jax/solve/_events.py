"""Terminal events of a retrieval, built in one place for `simulate` and the tuning's
differentiable solve: the final length, slack, and the hand-over of the two-phase
quasi-static solve.  Their times are located by Newton's method with the tolerances of
the scenario's longitudinal model (`AbstractLongitudinalModel.event_root_tol`)."""

from __future__ import annotations

import diffrax
import optimistix as optx

from ..model import ETA, N_STATE, model_for, slack_measure


def make_event(conditions, root_tol) -> diffrax.Event:
    """A diffrax `Event` over `conditions` (one cond_fn(t, y, args, **kw), or a tuple of
    them: the first to fire wins) whose time is found by Newton's method with `root_tol`
    = (rtol, atol)."""
    rtol, atol = root_tol
    return diffrax.Event(cond_fn=conditions, root_finder=optx.Newton(rtol=rtol, atol=atol))


def root_tol_for(options):
    """(rtol, atol) [rad] of the event time for the scenario's longitudinal model."""
    return model_for(options).event_root_tol


def retrieval_events(eta_final, root_tol, handover=None) -> diffrax.Event:
    """Final length reached (eta = eta_final) and slack (`model.slack_measure`), on the
    state of `simulate` (the physical state, then the running monitors; args a `System`);
    with `handover` = (model, ratio) also the hand-over of the first phase of a two-phase
    model, when `model.handover_measure` reaches `ratio`."""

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
