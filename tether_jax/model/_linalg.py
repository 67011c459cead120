"""Small dense linear algebra of the acceleration solve: unrolled elimination for the 8x8
mass matrix of A1-A8, its forward-mode assembly, and the implicit-function derivative of
a solve."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


def solve_unrolled(M, b):
    """Solve M x = b for a small dense M by unrolled Gaussian elimination.

    No pivoting: the mass matrix of A1-A8 is dominated by its diagonal (unit or
    1 + nu/3 entries; off-diagonal couplings are O(k) and O(k nu)), except the
    C1/C2 block, whose 2x2 determinant is -8/105 - 4 nu/525, bounded away from 0.  Unrolled
    code is about twice as fast as `jnp.linalg.solve` under `vmap` for n = 8.
    """
    return lu_solve_unrolled(lu_unrolled(M), b)


def lu_unrolled(M):
    """Doolittle LU factors of a small dense M (no pivoting; see `solve_unrolled`), as
    nested lists of scalars: (L multipliers, U rows)."""
    n = M.shape[0]
    A = [[M[i, j] for j in range(n)] for i in range(n)]
    Lf = [[None] * n for _ in range(n)]
    for c in range(n):
        inv = 1.0 / A[c][c]
        for r in range(c + 1, n):
            f = A[r][c] * inv
            Lf[r][c] = f
            for j in range(c + 1, n):
                A[r][j] = A[r][j] - f * A[c][j]
    return Lf, A


def lu_solve_unrolled(factors, b):
    """Solve with the factors of `lu_unrolled` (forward then back substitution)."""
    Lf, U = factors
    n = b.shape[0]
    x = [b[i] for i in range(n)]
    for c in range(n):
        for r in range(c + 1, n):
            x[r] = x[r] - Lf[r][c] * x[c]
    out = [None] * n
    for r in reversed(range(n)):
        acc = x[r]
        for j in range(r + 1, n):
            acc = acc - U[r][j] * out[j]
        out[r] = acc / U[r][r]
    return jnp.stack(out)


def mass_and_bias(affine_residual, n: int = 8, dtype=jnp.float64):
    """(M, r0) of an affine map r(x) = M x + r0, by one forward-mode pass."""
    zeros = jnp.zeros((n,), dtype=dtype)

    def f(x):
        r = affine_residual(x)
        return r, r

    M, r0 = jax.jacfwd(f, has_aux=True)(zeros)
    return M, r0


@eqx.filter_custom_jvp
def implicit_solution(fns, args):
    """z = solve(args)[0], the root of residual(z, args) = 0 (n = 8 unknowns), with its
    derivative by the implicit function theorem: dz = -(dr/dz)^-1 (dr/dargs) dargs.

    fns = (solve, residual), module-level functions: solve(args) -> (z, J) with J the
    Jacobian dr/dz at z (or None: then it is formed by forward mode at z).  One JVP of
    the residual at the solution and one solve with J, instead of differentiating
    through the forward-mode assembly and the elimination: about 10x cheaper to
    backpropagate, much smaller to compile, and exact for an affine residual (the
    acceleration solve of A1-A8).  The rule is linear in the tangents, so JAX
    transposes it for reverse mode (one VJP of r and one solve with J^T)."""
    return fns[0](args)[0]


@implicit_solution.def_jvp
def _implicit_solution_jvp(primals, tangents):
    (fns, args), (_, t_args) = primals, tangents
    solve, residual = fns
    z, J = solve(args)
    if J is None:
        J = jax.jacfwd(residual)(z, args)
    is_perturbed = jax.tree.map(lambda t: t is not None, t_args, is_leaf=lambda x: x is None)
    diff, rest = eqx.partition(args, is_perturbed)
    t_diff, _ = eqx.partition(t_args, is_perturbed, is_leaf=lambda x: x is None)
    _, t_r = jax.jvp(lambda d: residual(z, eqx.combine(d, rest)), (diff,), (t_diff,))
    return z, solve_unrolled(J, -t_r)
