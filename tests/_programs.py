"""Programs the tests compile themselves, kept across processes.

A test that jits its own closure (`jax.jit(jax.grad(lambda z: ...))`) traces and lowers
it again in every run, warm compilation cache or not: the persistent cache keys a
program on its lowered form, and `tether_jax.solve.exported_jit` refuses closures (the
values they capture would not be in its key).  These are the same computations written
as module-level functions of explicit arguments, so `exported_jit` keeps their lowered
programs and a warm run loads them instead of tracing (the quasi-static gradient check
alone traced for ~25 s of a warm suite; docs/performance.md, "The test suite's time").
This file is in each program's key: editing it re-exports them.

Arguments are positional, the values a test varies first, then the problem as pytrees
(arrays traced, everything else static, as in `eqx.filter_jit`).
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from tether_jax import tuning as tu
from tether_jax.model import vector_field, vector_field_and_thrusts
from tether_jax.solve import exported_jit


def scaled_gains(scenario, z):
    """The scenario with K_c and K_gamma.const multiplied by (1 + z[0]), (1 + z[1])."""
    g = scenario.control.gains
    return eqx.tree_at(
        lambda t: (t.control.gains.K_c, t.control.gains.K_gamma.const),
        scenario,
        (g.K_c * (1 + z[0]), g.K_gamma.const * (1 + z[1])),
    )


def _scaled_gains_loss(z, params, scenario, objective, config):
    """`tuning.case_loss` of the scenario with its gains scaled by `scaled_gains`."""
    return tu.case_loss(params, scaled_gains(scenario, z), objective, config)


def _scaled_gains_grad(z, params, scenario, objective, config):
    """d case_loss / dz (reverse mode) of `_scaled_gains_loss`."""
    return jax.grad(lambda x: _scaled_gains_loss(x, params, scenario, objective, config)[0])(z)


def _scaled_gains_loss_and_end_jacobian(z, params, scenario, objective, config):
    """One reverse-mode program for the Jacobian of (loss, s at the retrieval's end)."""

    def f(x):
        J, (_, m) = _scaled_gains_loss(x, params, scenario, objective, config)
        return jnp.stack([J, m["s_end"]])

    return jax.jacrev(f)(z)


def _per_case_grads(x, tset, inputs, mult, off, objective, config):
    """Per case, the gradient of its loss at the normalized tuned coordinates x (the
    terms that `tuning.batch_loss` averages), by vmap of grad."""

    def one(z, inputs, mult, off):
        params, scenario = tset.apply(mult * tset.values(z) + off, inputs)
        return tu.case_loss(params, scenario, objective, config)[0]

    return jax.vmap(jax.grad(one), in_axes=(None, 0, 0, 0))(x, inputs, mult, off)


def _solve_case(params, scenario, objective, config):
    """`tuning.solve_case`, jitted as a program of its own."""
    return tu.solve_case(params, scenario, objective, config)


scaled_gains_loss = exported_jit(_scaled_gains_loss, name="scaled_gains_loss")
scaled_gains_grad = exported_jit(_scaled_gains_grad, name="scaled_gains_grad")
scaled_gains_loss_and_end_jacobian = exported_jit(
    _scaled_gains_loss_and_end_jacobian, name="scaled_gains_loss_and_end_jacobian"
)
per_case_grads = exported_jit(_per_case_grads, name="per_case_grads")
solve_case = exported_jit(_solve_case, name="solve_case")


def _fields_and_vjps(thetas, ys, cotangents, system):
    """At each (theta, y): the vector field with the acceleration solve differentiated by
    the implicit function theorem (`model.vector_field`) and by differentiating through
    its assembly and elimination (`vector_field_and_thrusts(..., implicit=False)`), and
    for each the VJP of the cotangent with respect to the state, m_s and K_c."""

    def direct(t, y, s):
        return vector_field_and_thrusts(t, y, s, implicit=False)[0]

    def vjp(fn):
        def one(t, y, c):
            _, pb = jax.vjp(lambda yy, s: fn(t, yy, s), y, system)
            g_y, g_sys = pb(c)
            return g_y, g_sys.params.m_s, g_sys.control.gains.K_c

        return jax.vmap(one)(thetas, ys, cotangents)

    fields = [
        jax.vmap(lambda t, y, f=f: f(t, y, system))(thetas, ys) for f in (direct, vector_field)
    ]
    return fields, (vjp(direct), vjp(vector_field))


fields_and_vjps = exported_jit(_fields_and_vjps, name="fields_and_vjps")
