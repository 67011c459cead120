"""Gradient-based tuning: the objective, its gradients (against central finite differences,
vmap(grad) vs grad(vmap), finiteness over a whole retrieval), the stability region and its
projection, the tuning loop with checkpoint/resume, and bad input.

Compilation dominates the cost of these tests (a gradient program takes ~1 min to
compile on the 2-core machine), so the gradient tests share one program: the same
tuned fields, batch size, objective and configuration, with the tolerances passed as
arrays (traced, not static) so that tight-tolerance and default-tolerance runs, and
different retrieval lengths, reuse it.
"""

import dataclasses
import json
import re
import subprocess
import sys

import _programs as programs
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax import sweep
from tether_jax import tuning as tu
from tether_jax.model import System, initial_state

FIELDS = (
    "gains.K_0.const",
    "gains.K_0.per_inv_eta",
    "gains.K_alpha.per_inv_eta",
    "gains.K_gamma.const",
    "gains.K_A1.const",
    "gains.K_B2.per_inv_eta",
    "gains.K_c",
    "gains.L_T",
    "schedule.L1",
    "schedule.law.c_tilde",
)
OBJECTIVE = tu.Objective()


def config(rtol):
    # tolerances as arrays: one compiled program for every tolerance
    return tu.GradConfig(
        rtol=jnp.asarray(rtol), atol=jnp.asarray(rtol * 1e-2), max_steps=200_000, gate_width=100.0
    )


def fig4_spec(**set_):
    spec = sweep.load_spec("examples/sweeps/fig4-dispersions.toml")
    return dataclasses.replace(spec, set={**spec.set, **set_})


# 100 km -> 15 km: the Eq. 17 phase, the switch-on at L_on = L1 = 20 km and 5 km of
# thruster control; a 2 N thrust limit makes the alpha thruster saturate
SHORT = {"params.L_final": 15e3, "params.thrust_limit": 2.0}


@pytest.fixture(scope="module")
def short_case():
    spec = fig4_spec(**SHORT)
    tset = tu.tunables(sweep.base_inputs(spec), FIELDS)
    return spec, tset, tu.case_batch(spec, [0, 1], tset)


# ---- the differentiable solve ------------------------------------------------------------


def _random_states(sc, n, seed=0):
    rng = np.random.default_rng(seed)
    y0 = np.asarray(initial_state(sc.q0, sc.qd0))
    ys = np.tile(y0, (n, 1))
    ys[:, :8] += rng.normal(scale=[0.2, 0.05, 1e-4, 1e-4, 1e-4, 1e-4, 1e-3, 1e-4], size=(n, 8))
    ys[:, 8:16] = rng.normal(scale=0.1, size=(n, 8)) * np.array(
        [1, 1, 1e-2, 1e-2, 1e-2, 1e-2, 1e-3, 1e-3]
    )
    ys[:, 16] = rng.uniform(np.log(0.003), np.log(0.5), size=n)  # 300 m .. 50 km
    return jnp.asarray(ys)


@pytest.mark.parametrize("name", ["fig2", "fig4"])
def test_implicit_derivative_of_the_acceleration_solve(name):
    """`system.vector_field` differentiates its acceleration solve by the implicit
    function theorem (`dynamics.implicit_solution`); its values and its VJP equal those
    of the reference that differentiates through the assembly and the elimination
    (`vector_field_and_thrusts(..., implicit=False)`), with respect to the state and to
    parameters, at random states."""
    sc = tu.smooth_scenario(tj.get_scenario(name), 20.0, 100.0)
    sys_ = System(tj.paper_params(), sc.control, sc.schedule, sc.options)
    ys = _random_states(sc, 16)
    thetas = jnp.linspace(0.0, 3.0, 16)
    ct = jnp.asarray(np.random.default_rng(1).normal(size=ys.shape))
    (ref, new), (a, b) = programs.fields_and_vjps(thetas, ys, ct, sys_)
    np.testing.assert_allclose(new, ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(ref))))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(x))))


def test_solve_case_matches_simulate_with_the_hard_clip():
    """The s-parametrized solve is the same retrieval as `simulate` (theta-based)."""
    p = tj.Params(L_final=jnp.asarray(15e3), thrust_limit=jnp.asarray(5.0))
    sc = tj.get_scenario("fig4")
    cfg = tu.GradConfig(clip_sharpness=None, gate_width=None)
    m = programs.solve_case(p, sc, OBJECTIVE, cfg)
    r = tj.simulate(p, sc)
    assert bool(m["ok"]) and not bool(m["slack"])
    assert float(m["s_end"]) == pytest.approx(float(m["s_final"]), rel=1e-12)
    np.testing.assert_allclose(float(m["time_s"]), float(r.summary["retrieval_time_s"]), rtol=1e-6)
    np.testing.assert_allclose(
        float(m["theta_end"]), float(r.summary["retrieval_angle_rad"]), rtol=1e-6
    )
    # the smooth |T| undercounts by <= delta = 1e-3 N per thruster and second
    imp = float(r.summary["impulse_total_Ns"])
    deficit = imp - float(m["impulse_Ns"])
    assert 0.0 <= deficit <= 3 * 1e-3 * float(r.summary["retrieval_time_s"])
    np.testing.assert_allclose(
        np.asarray(m["final_q"]), np.asarray(r.final_state[:8]), rtol=1e-4, atol=1e-7
    )


# ---- gradients ---------------------------------------------------------------------------


def test_gradient_matches_central_finite_differences(short_case):
    """Gradient of the batch loss (smooth clip, saturating alpha thruster, smooth switch-on
    at L_on, schedule fields L1 and c~) against central differences at rtol 1e-9:
    relative error <= 1e-3 along random directions and for the largest components."""
    spec, tset, batch = short_case
    cfg = config(1e-9)
    x = jnp.zeros(tset.size)
    (J, aux), g = tu.value_and_grad(x, tset, batch, OBJECTIVE, cfg)
    assert np.all(np.isfinite(np.asarray(g))) and np.isfinite(float(J))
    # the alpha thruster does saturate in this case (hard clip, forward)
    r = tj.simulate(
        tj.Params(L_final=jnp.asarray(15e3), thrust_limit=jnp.asarray(2.0)), tj.get_scenario("fig4")
    )
    assert float(np.nanmax(np.abs(np.asarray(r.history["T_alpha"])))) == pytest.approx(2.0)
    f = lambda z: float(tu.loss_only(z, tset, batch, OBJECTIVE, cfg)[0])  # noqa: E731
    h = 1e-4
    rng = np.random.default_rng(0)
    dirs = [v / np.linalg.norm(v) for v in rng.normal(size=(2, tset.size))]
    for i in np.argsort(-np.abs(np.asarray(g)))[:3]:
        dirs.append(np.eye(tset.size)[i])
    for v in dirs:
        fd = (f(x + h * v) - f(x - h * v)) / (2 * h)
        ad = float(np.asarray(g) @ v)
        assert ad == pytest.approx(fd, rel=1e-3, abs=1e-6 * float(np.linalg.norm(g)))
    # every field matters here: none of the gradient entries is exactly zero except L_T
    # (the floor acts only below L_T = 3 km)
    zero = [n for n, gi in zip(tset.names, np.asarray(g), strict=True) if gi == 0.0]
    assert zero == ["gains.L_T"]


def test_vmap_of_grad_equals_grad_of_vmap(short_case):
    spec, tset, batch = short_case
    cfg = config(1e-6)
    x = jnp.asarray(np.random.default_rng(3).normal(scale=0.01, size=tset.size))
    (_, aux), g_batch = tu.value_and_grad(x, tset, batch, OBJECTIVE, cfg)

    g_cases = programs.per_case_grads(x, tset, batch.inputs, batch.mult, batch.off, OBJECTIVE, cfg)
    np.testing.assert_allclose(
        np.mean(np.asarray(g_cases), axis=0), np.asarray(g_batch), rtol=1e-10, atol=1e-12
    )
    assert not np.allclose(g_cases[0], g_cases[1])  # the two cases really differ


def test_gradient_finite_over_the_whole_retrieval():
    """Full Fig. 4 retrieval (100 km -> 250 m, ~11k steps): finite loss and gradient."""
    spec = fig4_spec()
    tset = tu.tunables(sweep.base_inputs(spec), FIELDS)
    batch = tu.case_batch(spec, [0, 1], tset)
    (J, aux), g = tu.value_and_grad(jnp.zeros(tset.size), tset, batch, OBJECTIVE, config(1e-6))
    m = aux[2]
    assert np.all(np.asarray(m["ok"])) and not np.any(np.asarray(m["slack"]))
    assert np.all(np.asarray(m["num_steps"]) > 5000)
    assert np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g)))
    assert np.all(np.asarray(g) != 0.0)  # L_T now acts (below 3 km)
    # the paper's Fig. 4 impulse (9255 N s, docs/reproduction.md) for the dispersed cases
    assert 7000 < float(np.mean(np.asarray(m["impulse_Ns"]))) < 12000


# ---- tuning loop, checkpoints ------------------------------------------------------------


def test_tune_checkpoint_and_resume_continue_the_same_run(short_case, tmp_path):
    spec, _, _ = short_case
    kw = dict(
        fields=FIELDS,
        train=[0, 1],
        learning_rate=0.01,
        objective=OBJECTIVE,
        config=config(1e-6),
        progress=False,
    )
    straight = tu.tune(spec, iterations=2, checkpoint=tmp_path / "a.json", **kw)
    first = tu.tune(spec, iterations=1, checkpoint=tmp_path / "b.json", **kw)
    state = json.loads((tmp_path / "b.json").read_text())
    assert state["iteration"] == 1 and len(state["history"]) == 2  # step 0 + final eval
    resumed = tu.tune(spec, iterations=2, checkpoint=tmp_path / "b.json", resume=True, **kw)
    assert [e["iteration"] for e in resumed.history] == [0, 1, 2]
    for k, v in straight.final.items():
        assert resumed.final[k] == pytest.approx(v, rel=1e-12, abs=1e-12)
    assert straight.history[0]["loss"] == pytest.approx(first.history[0]["loss"], rel=1e-14)
    assert straight.final != straight.initial
    # a small first step (warm-up: 1e-3 in x) along -grad lowers the loss (this short
    # case's landscape is rough: its end state at 15 km is mid-vibration, so no more is
    # asserted); the tuned values stay in the stability region
    assert straight.history[1]["loss"] < straight.history[0]["loss"]
    params, scenario = sweep.base_inputs(spec)
    tset = tu.tunables((params, scenario), FIELDS)
    tuned = tset.apply(jnp.asarray([straight.final[n] for n in FIELDS]), (params, scenario))
    tu.check_stability(*tuned)
    # a finished run resumed with the same iteration count does nothing more
    again = tu.tune(spec, iterations=2, checkpoint=tmp_path / "b.json", resume=True, **kw)
    assert len(again.history) == 3 and again.final == resumed.final


def test_resume_refuses_a_checkpoint_of_another_run(short_case, tmp_path):
    spec, _, _ = short_case
    path = tmp_path / "c.json"
    path.write_text(
        json.dumps(
            {
                "format": tu.CHECKPOINT_FORMAT,
                "identity": {"spec_hash": "x"},
                "history": [],
                "iteration": 0,
            }
        )
    )
    with pytest.raises(ValueError, match="different tuning run"):
        tu.tune(
            spec,
            fields=FIELDS,
            train=2,
            checkpoint=path,
            resume=True,
            progress=False,
            config=config(1e-6),
        )
    with pytest.raises(ValueError, match="checkpoint exists"):
        tu.tune(spec, fields=FIELDS, train=2, checkpoint=path, progress=False, config=config(1e-6))


# ---- objective pieces, region, projection -------------------------------------------------


def test_cvar_is_the_mean_of_the_worst_fraction():
    losses = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0])
    assert float(tu.aggregate(losses)) == pytest.approx(3.0)
    assert float(tu.aggregate(losses, 0.4)) == pytest.approx(4.5)  # worst 2 of 5
    assert float(tu.aggregate(losses, 0.3)) == pytest.approx(4.5)  # ceil(1.5) = 2
    assert float(tu.aggregate(losses, 1.0)) == pytest.approx(3.0)
    g = jax.grad(lambda v: tu.aggregate(v, 0.4))(losses)
    np.testing.assert_allclose(g, [0, 0.5, 0, 0.5, 0])


def test_tension_term_is_a_soft_hinge():
    obj = tu.Objective(tension_floor=0.2, tension_temperature=0.02, tension_window=1e-3)
    base = {
        "impulse_Ns": 0.0,
        "final_q": jnp.zeros(8).at[0].set(jnp.pi),
        "final_qd": jnp.zeros(8),
        "time_s": 0.0,
        "s_final": 1.0,
        "s_end": 1.0,
    }
    # tension 1 N (z = -40) for 10 rad: negligible
    far = tu.loss_terms({**base, "tension_integral_rad": 10.0 * np.exp(-40.0)}, obj)
    assert float(far["tension"]) < 1e-10
    # 0.1 N below the floor for 1e-2 rad: ~ w_T [(floor - T) + tau ln(duration / W)]
    below = tu.loss_terms({**base, "tension_integral_rad": 1e-2 * np.exp(5.0)}, obj)
    expect = 10.0 * (0.1 + 0.02 * np.log(10.0))
    assert float(below["tension"]) == pytest.approx(expect, rel=1e-3)
    assert float(
        tu.soft_min_tension({"tension_integral_rad": 1e-3 * np.exp(5.0)}, obj)
    ) == pytest.approx(0.1)


def test_stability_region_and_projection():
    params, scenario = sweep.base_inputs(fig4_spec())
    region = tu.StabilityRegion.along(params, scenario)
    assert region.L[0] == pytest.approx(250.0) and region.L[-1] == pytest.approx(20e3)
    # eta' = c~ = -0.36 from 20 to 10 km, then c~ L2 / L: -14.4 at 250 m
    assert float(np.min(region.eta_p)) == pytest.approx(-14.4, rel=1e-6)
    assert float(np.max(region.eta_p)) == pytest.approx(-0.36, rel=1e-6)
    d = region.deficits(scenario.control.gains)
    # Fig. 4: K_gamma = 2 + 2/(-eta') >= 2 + 2/14.4 at 250 m
    assert d["K_gamma"] == pytest.approx(2.002 - (2.0 + 2.0 / 14.4), rel=1e-9)
    assert all(v < 0 for v in d.values())
    tset = tu.tunables((params, scenario), FIELDS)
    v = np.asarray(tset.initial).copy()
    v[tset.names.index("gains.K_gamma.const")] = 1.0  # K_gamma min = 1.139 < 2
    v[tset.names.index("gains.K_c")] = 0.0
    v[tset.names.index("schedule.law.c_tilde")] = -5.0  # outside its box
    w = tu.project(v, tset, (params, scenario))
    tuned = tset.apply(jnp.asarray(w), (params, scenario))
    d2 = tu.StabilityRegion.along(*tuned).deficits(tuned[1].control.gains)
    assert d2["K_gamma"] == pytest.approx(0.0, abs=1e-9)  # on the (margin) boundary
    assert d2["K_c"] == pytest.approx(0.0, abs=1e-9)
    assert w[tset.names.index("schedule.law.c_tilde")] == -2.0
    untouched = [
        n for n in FIELDS if n not in ("gains.K_gamma.const", "gains.K_c", "schedule.law.c_tilde")
    ]
    for n in untouched:
        assert w[tset.names.index(n)] == v[tset.names.index(n)]
    # L1 moves L_on with it (tied in the preset)
    i = tset.names.index("schedule.L1")
    v = np.asarray(tset.initial).copy()
    v[i] = 25e3
    p2, s2 = tset.apply(jnp.asarray(v), (params, scenario))
    assert float(s2.control.L_on) == 25e3 and float(s2.schedule.L1) == 25e3


# ---- bad input: a clear error before any compute -------------------------------------------


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(objective=dict(impulse=0.0)), "LossWeights.impulse must be > 0"),
        (dict(objective=dict(tension=-1.0)), "LossWeights.tension must be > 0"),
        (dict(objective=dict(rotation=-1.0)), "LossWeights.rotation must be >= 0"),
        (dict(train=[]), "empty training batch"),
        (dict(train=0), "empty training batch"),
        (dict(cvar=1.5), "cvar must be None or in (0, 1]"),
        (dict(learning_rate=0.0), "learning_rate must be > 0"),
        (dict(fields=["q0.alpha"]), "cannot tune 'q0.alpha'"),
        (dict(fields=["gains.K_nope.const"]), "has no field 'K_nope'"),
        (dict(train=[1_000_001]), "training indices must be <"),
    ],
)
def test_bad_input_is_refused_before_compute(kwargs, needle, monkeypatch):
    def no_compute(*a, **k):
        raise AssertionError("computed despite bad input")

    monkeypatch.setattr(tu, "value_and_grad", no_compute)
    kwargs = dict(kwargs)
    with pytest.raises(ValueError, match=re.escape(needle)):
        if "objective" in kwargs:
            kwargs["objective"] = tu.Objective(weights=tu.LossWeights(**kwargs["objective"]))
        tu.tune(fig4_spec(**SHORT), progress=False, **kwargs)


def test_gains_outside_the_stability_region_are_refused(monkeypatch):
    monkeypatch.setattr(tu, "value_and_grad", lambda *a, **k: pytest.fail("computed"))
    spec = fig4_spec(**{"gains.K_gamma.const": 1.5, "gains.K_B2.const": 0.0})
    with pytest.raises(ValueError, match=r"K_gamma falls to 1\.639 <= 2.*K_B2 falls to 1\.389"):
        tu.tune(spec, progress=False)


def test_tuned_field_dispersed_absolute_is_refused():
    spec = sweep.load_spec("examples/sweeps/fig2-dispersions.toml")
    tset = tu.tunables(sweep.base_inputs(spec), ["schedule.c_tilde", "gains.K_c"])
    with pytest.raises(ValueError, match="'schedule.c_tilde' is both tuned and dispersed"):
        tu.case_batch(spec, [0], tset)
    # mode "scale" (gains.K_c x U(0.8, 1.2)) is kept relative to the tuned value
    tset = tu.tunables(sweep.base_inputs(spec), ["gains.K_c"])
    b = tu.case_batch(spec, [0, 1, 2], tset)
    draws = sweep.draw(spec, [0, 1, 2])["gains.K_c"]
    np.testing.assert_array_equal(np.asarray(b.mult[:, 0]), draws)
    assert np.all((0.8 <= draws) & (draws <= 1.2))


def test_tuning_L_on_needs_a_smooth_switch_on(monkeypatch):
    monkeypatch.setattr(tu, "value_and_grad", lambda *a, **k: pytest.fail("computed"))
    with pytest.raises(ValueError, match="needs a smooth switch-on"):
        tu.tune(fig4_spec(**SHORT), fields=["schedule.L1"], config=tu.GradConfig(), progress=False)


def test_grad_config_validation():
    with pytest.raises(ValueError, match="does not support events"):
        tu.GradConfig(adjoint="backsolve")
    with pytest.raises(ValueError, match="adjoint must be one of"):
        tu.GradConfig(adjoint="magic")
    with pytest.raises(ValueError, match="clip_sharpness must be None or > 0"):
        tu.GradConfig(clip_sharpness=0.0)
    with pytest.raises(ValueError, match="Objective.tension_temperature must be > 0"):
        tu.Objective(tension_temperature=0.0)


@pytest.mark.parametrize(
    "args, needle",
    [
        (
            ["tune", "examples/sweeps/fig4-dispersions.toml", "--w-impulse", "0"],
            "LossWeights.impulse must be > 0",
        ),
        (
            ["tune", "examples/sweeps/fig4-dispersions.toml", "--fields", "gains.K_x.const"],
            "has no field 'K_x'",
        ),
        (["tune", "missing.toml"], "missing.toml: no such file"),
        (["tune-report", "--scenarios", "fig9"], "unknown scenario 'fig9'"),
        (
            ["tune-report", "--spec", "fig9=examples/sweeps/fig2-dispersions-qs.toml"],
            "expected SCENARIO=PATH",
        ),
        (["tune-report", "--spec", "fig2=missing.toml"], "no such sweep spec: missing.toml"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(args, needle):
    r = subprocess.run(
        [sys.executable, "-m", "tether_jax.cli", *args], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr


@pytest.mark.slow
def test_gradient_through_the_slack_event_matches_finite_differences():
    """A retrieval that goes slack (Fig. 2 at c~ = -2: 3 - eta'^2 < 0, the tether cannot
    stay taut) stops at the slack event; the loss (impulse so far, incomplete penalty
    through the event location) is differentiated through the event's root."""
    p = tj.Params(L_final=50e3)
    # (the alpha thruster saturates deeply here: K_0 has no gradient to speak of); the
    # gains scaled about K_c = 1, K_gamma = 2 (`_programs.scaled_gains`)
    sc = eqx.tree_at(
        lambda t: (t.control.gains.K_c, t.control.gains.K_gamma.const),
        tj.get_scenario("fig2", c_tilde=-2.0),
        (1.0, 2.0),
    )
    cfg = tu.GradConfig(rtol=1e-9, atol=1e-11)
    args = (p, sc, OBJECTIVE, cfg)

    def f(z):
        return programs.scaled_gains_loss(z, *args)

    J, (terms, m) = f(jnp.zeros(2))
    assert bool(m["slack"]) and float(m["s_end"]) < 0.2 * float(m["s_final"])
    assert float(terms["incomplete"]) > 0
    # one reverse-mode program for both: the loss gradient and the event's sensitivity
    jac = programs.scaled_gains_loss_and_end_jacobian(jnp.zeros(2), *args)
    g, ds = jac[0], jac[1]
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g) != 0.0)
    h = 1e-2  # the loss (~15) carries ~1e-8 of solver noise: h = 1e-4 would amplify it
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(f(e)[0]) - float(f(-e)[0])) / (2 * h)
        assert float(g[i]) == pytest.approx(fd, rel=1e-3)
    # the event location itself moves with K_c (its sensitivity is not zero)
    assert abs(float(ds[0])) > 1e-6


@pytest.mark.slow
def test_gradient_through_the_quasi_static_model_matches_finite_differences():
    """Issue 7, item 5: gradients flow through the quasi-static longitudinal model (the
    slaved C2 solve, differentiated by the implicit function theorem, and the averaged
    fast mode; `ModelOptions(longitudinal="quasi_static")`, whose training solve uses
    the reduced model from the start) on Fig. 4, 100 -> 15 km (the Eq. 17 phase and 5 km
    of thruster control): the loss gradient along K_c and K_gamma matches central finite
    differences.  Without the slack event: its gradient is tested on the full model
    above, and its Newton root find through the slaved solve multiplies the compile time
    of this program (~1 min forward) several times."""
    p = tj.Params(L_final=15e3)
    sc = tj.get_scenario("fig4", options=tj.ModelOptions(longitudinal="quasi_static"))
    cfg = tu.GradConfig(rtol=1e-10, atol=1e-12, slack_event=False)
    args = (p, sc, OBJECTIVE, cfg)  # K_c, K_gamma scaled by (1 + z): _programs.scaled_gains

    def f(z):
        return programs.scaled_gains_loss(z, *args)

    J, (terms, m) = f(jnp.zeros(2))
    assert bool(m["ok"]) and np.isfinite(float(J))
    g = programs.scaled_gains_grad(jnp.zeros(2), *args)
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g) != 0.0)
    # measured: relative error 1.2e-4 (K_c) and 1.6e-5 (K_gamma) at h = 1e-2; at rtol 1e-8
    # solver noise dominates below h ~ 1e-2 (1e-3 to 2e-1 at h = 1e-4)
    h = 1e-2
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(f(e)[0]) - float(f(-e)[0])) / (2 * h)
        assert float(g[i]) == pytest.approx(fd, rel=1e-3)


def test_the_differentiable_solve_locates_slack_with_the_models_tolerance():
    """The tuning's slack event uses the event-time tolerance of the scenario's
    longitudinal model, as `simulate` does (the quasi-static model's looser one: its
    slack measure is noisy at 1e-12, where Newton on the event time can stall)."""
    from tether_jax.solve import retrieval_events

    for longitudinal, tol in (("full", (1e-10, 1e-12)), ("quasi_static", (1e-8, 1e-8))):
        options = tj.ModelOptions(longitudinal=longitudinal)
        ev = tu.slack_event(options)
        assert (ev.root_finder.rtol, ev.root_finder.atol) == tol
        ref = retrieval_events(-1.0, tj.model_for(options).event_root_tol)
        assert (ref.root_finder.rtol, ref.root_finder.atol) == tol
