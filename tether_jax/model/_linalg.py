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
    C1/C2 block, whose 2x2 determinant is -8/105 - 4 nu/525, bounded away from 0.  The
    unrolled code was chosen over `jnp.linalg.solve` under `vmap` for n = 8 as the faster
    (no benchmark in the repository records the comparison).

    Args:
        M: the (n, n) matrix.
        b: the (n,) right-hand side.

    Returns:
        x, shape (n,).
    """
    return lu_solve_unrolled(lu_unrolled(M), b)


def lu_unrolled(M):
    """Doolittle LU factors of a small dense M (no pivoting; see `solve_unrolled`).

    Args:
        M: the (n, n) matrix, or its entries as n rows of n scalars (Python zeros in
            them are structural: their eliminations are skipped).

    Returns:
        (L multipliers, U rows), nested lists of scalars.
    """
    if isinstance(M, list):  # entries (`model.mass_entries`): literal zeros are skipped
        n = len(M)
        A = [list(row) for row in M]
    else:
        n = M.shape[0]
        A = [[M[i, j] for j in range(n)] for i in range(n)]
    Lf = [[0.0] * n for _ in range(n)]
    for c in range(n):
        inv = 1.0 / A[c][c]
        for r in range(c + 1, n):
            if _is_zero(A[r][c]):
                continue
            f = A[r][c] * inv
            Lf[r][c] = f
            for j in range(c + 1, n):
                if not _is_zero(A[c][j]):
                    A[r][j] = A[r][j] - f * A[c][j]
    return Lf, A


def _is_zero(x) -> bool:
    """A structural zero: a Python number 0 (not a traced value that may be 0)."""
    return isinstance(x, int | float) and x == 0


def lu_solve_unrolled(factors, b):
    """Solve with the factors of `lu_unrolled` (forward then back substitution).

    Args:
        factors: (L multipliers, U rows) from `lu_unrolled`.
        b: the (n,) right-hand side.

    Returns:
        x, shape (n,).
    """
    Lf, U = factors
    n = b.shape[0]
    x = [b[i] for i in range(n)]
    for c in range(n):
        for r in range(c + 1, n):
            if not _is_zero(Lf[r][c]):
                x[r] = x[r] - Lf[r][c] * x[c]
    out = [None] * n
    for r in reversed(range(n)):
        acc = x[r]
        for j in range(r + 1, n):
            if not _is_zero(U[r][j]):
                acc = acc - U[r][j] * out[j]
        out[r] = acc / U[r][r]
    return jnp.stack(out)


def mass_and_bias(affine_residual, n: int = 8, dtype=jnp.float64):
    """The matrix and offset of an affine map, by one forward-mode pass.

    Args:
        affine_residual: x -> r(x) = M x + r0, x of shape (n,).
        n: the number of unknowns.
        dtype: the dtype of x.

    Returns:
        (M, r0): the (n, n) Jacobian and r(0).
    """
    zeros = jnp.zeros((n,), dtype=dtype)

    def f(x):
        r = affine_residual(x)
        return r, r

    M, r0 = jax.jacfwd(f, has_aux=True)(zeros)
    return M, r0


# ---- the mass matrix of A1-A8 and its structure ----------------------------------------
#
# In q = (alpha, gamma, A1, A2, B1, B2, C1, C2) the mass matrix of A1-A8 is an arrow:
# every row has entries in the rigid columns (alpha'', gamma''; also through eta'' of a
# state-dependent schedule), the transverse rows have a unit diagonal and nothing else,
# the C rows a 2x2 block, and the rigid rows couple to the transverse columns only
# (alpha to B1, B2; gamma to A1, A2): the `residual` has no other second derivatives
# (docs/model.md).  Nonzero rows per column:
ARROW_ROWS = (
    range(8),
    range(8),
    (1, 2),
    (1, 3),
    (0, 4),
    (0, 5),
    (6, 7),
    (6, 7),
)
# columns with disjoint rows share one forward-mode tangent: 4 passes instead of 8
ARROW_COLORS = ((0,), (1,), (2, 4, 6), (3, 5, 7))


def mass_and_bias_arrow(affine_residual, dtype=jnp.float64):
    """The mass matrix and bias of the affine residual of A1-A8, r(x) = M x + r0.

    M has the arrow structure (`ARROW_ROWS`), so 4 forward-mode tangents (`ARROW_COLORS`)
    assemble it instead of 8.

    Args:
        affine_residual: x -> r(x), x the 8 accelerations.
        dtype: the dtype of x.

    Returns:
        (M, r0): the (8, 8) mass matrix (zero outside `ARROW_ROWS`) and r(0).
    """
    n = 8
    seeds = jnp.zeros((len(ARROW_COLORS), n), dtype)
    for k, cols in enumerate(ARROW_COLORS):
        seeds = seeds.at[k, list(cols)].set(1.0)
    zeros = jnp.zeros((n,), dtype)
    r0, lin = jax.linearize(affine_residual, zeros)
    D = jax.vmap(lin)(seeds)  # (colors, rows): each row's sum over its color's columns
    M = jnp.zeros((n, n), dtype)
    for k, cols in enumerate(ARROW_COLORS):
        for c in cols:
            rows = list(ARROW_ROWS[c])
            M = M.at[rows, c].set(D[k, rows])
    return M, r0


def solve_arrow(M, b):
    """Solve M x = b for the arrow-structured mass matrix of A1-A8 (`ARROW_ROWS`).

    The transverse and longitudinal blocks are eliminated into a 2x2 system for the rigid
    accelerations (Schur complement), then back-substituted: fewer flops than the dense
    elimination (docs/model.md, "Nondimensionalization"; XLA's count per member:
    benchmarks/profile_step.py, stage `accel_solve`), the same numbers to rounding.

    Args:
        M: the (8, 8) mass matrix; entries outside `ARROW_ROWS` are not read.
        b: the (8,) right-hand side.

    Returns:
        x, shape (8,).
    """
    return solve_arrow_entries([[M[i, j] for j in range(8)] for i in range(8)], b)


def solve_arrow_entries(m, b):
    """`solve_arrow` on the matrix's entries: m, 8 rows of 8 scalars (entries outside
    `ARROW_ROWS` are not read), as `model.mass_entries` gives them (no (8, 8) array
    between the assembly and the solve).

    Args:
        m: nested lists, m[i][j] = M[i, j].
        b: the (8,) right-hand side.

    Returns:
        x, shape (8,).
    """
    # longitudinal 2x2 block (rows/cols 6, 7), inverted explicitly (det bounded away from 0)
    det_c = m[6][6] * m[7][7] - m[6][7] * m[7][6]
    ic = ((m[7][7] / det_c, -m[6][7] / det_c), (-m[7][6] / det_c, m[6][6] / det_c))

    def c_solve(v6, v7):
        return ic[0][0] * v6 + ic[0][1] * v7, ic[1][0] * v6 + ic[1][1] * v7

    # D^-1 of b and of the rigid columns (u = D^-1 L), per block row
    tb = {i: b[i] / m[i][i] for i in (2, 3, 4, 5)}
    ta = {i: m[i][0] / m[i][i] for i in (2, 3, 4, 5)}
    tg = {i: m[i][1] / m[i][i] for i in (2, 3, 4, 5)}
    cb6, cb7 = c_solve(b[6], b[7])
    ca6, ca7 = c_solve(m[6][0], m[7][0])
    cg6, cg7 = c_solve(m[6][1], m[7][1])
    tb.update({6: cb6, 7: cb7})
    ta.update({6: ca6, 7: ca7})
    tg.update({6: cg6, 7: cg7})
    # Schur complement in the rigid rows (alpha couples to B1, B2; gamma to A1, A2)
    s00 = m[0][0] - m[0][4] * ta[4] - m[0][5] * ta[5]
    s01 = m[0][1] - m[0][4] * tg[4] - m[0][5] * tg[5]
    s10 = m[1][0] - m[1][2] * ta[2] - m[1][3] * ta[3]
    s11 = m[1][1] - m[1][2] * tg[2] - m[1][3] * tg[3]
    r0_ = b[0] - m[0][4] * tb[4] - m[0][5] * tb[5]
    r1_ = b[1] - m[1][2] * tb[2] - m[1][3] * tb[3]
    det_r = s00 * s11 - s01 * s10
    x0 = (s11 * r0_ - s01 * r1_) / det_r
    x1 = (s00 * r1_ - s10 * r0_) / det_r
    rest = [tb[i] - ta[i] * x0 - tg[i] * x1 for i in range(2, 8)]
    return jnp.stack([x0, x1, *rest])


def stack_entries(m, dtype):
    """The array of entries given as nested lists of scalars (Python numbers included):
    (8, 8) for a matrix's rows (`model.mass_entries`), (8,) for a flat list."""
    if isinstance(m[0], list):
        return jnp.stack([stack_entries(row, dtype) for row in m])
    return jnp.stack([jnp.asarray(x, dtype) for x in m])


def barrier(tree):
    """`jax.lax.optimization_barrier` on the array leaves of `tree` (Python numbers, such
    as the structural zeros of `mass_entries`, pass through)."""
    leaves, treedef = jax.tree.flatten(tree)
    where = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array)]
    held = jax.lax.optimization_barrier([leaves[i] for i in where])
    for i, x in zip(where, held, strict=True):
        leaves[i] = x
    return jax.tree.unflatten(treedef, leaves)


def solve_affine_arrow(affine_residual, dtype=jnp.float64):
    """The root of the affine residual of A1-A8, r(x) = M x + r0 = 0.

    M is assembled by `mass_and_bias_arrow` and solved by `solve_arrow`.  An optimization
    barrier keeps XLA from fusing the assembly into every operation of the solve (each
    would recompute the residual's terms, which is slower; the solve's cost is measured
    by benchmarks/profile_step.py, stage `accel_solve`).

    Args:
        affine_residual: x -> r(x), x the 8 accelerations.
        dtype: the dtype of x.

    Returns:
        (x, M): the accelerations and the mass matrix.
    """
    M, r0 = mass_and_bias_arrow(affine_residual, dtype=dtype)
    M, r0 = jax.lax.optimization_barrier((M, r0))
    return solve_arrow(M, -r0), M


@eqx.filter_custom_jvp
def implicit_solution(fns, args):
    """The root z of residual(z, args) = 0, differentiated by the implicit function theorem.

    dz = -(dr/dz)^-1 (dr/dargs) dargs: one JVP of the residual at the solution and one
    solve with J, instead of differentiating through the forward-mode assembly and the
    elimination: cheaper to backpropagate (measured in docs/tuning.md, "Gradients"),
    much smaller to compile, and exact for an affine residual (the acceleration solve of
    A1-A8).  The rule is linear in the tangents, so JAX transposes it for reverse mode
    (one VJP of r and one solve with J^T).

    Args:
        fns: (solve, residual[, linear_solve]), module-level functions: solve(args) ->
            (z, J) with J the Jacobian dr/dz at z (or None: then it is formed by forward
            mode at z), residual(z, args), and linear_solve(J, v) the solve with J
            (default: the dense `solve_unrolled`).
        args: the pytree the solution depends on.

    Returns:
        z = solve(args)[0] (n = 8 unknowns).
    """
    return fns[0](args)[0]


@implicit_solution.def_jvp
def _implicit_solution_jvp(primals, tangents):
    (fns, args), (_, t_args) = primals, tangents
    solve, residual = fns[:2]
    linear_solve = fns[2] if len(fns) > 2 else solve_unrolled
    z, J = solve(args)
    if J is None:
        J = jax.jacfwd(residual)(z, args)
    is_perturbed = jax.tree.map(lambda t: t is not None, t_args, is_leaf=lambda x: x is None)
    diff, rest = eqx.partition(args, is_perturbed)
    t_diff, _ = eqx.partition(t_args, is_perturbed, is_leaf=lambda x: x is None)
    _, t_r = jax.jvp(lambda d: residual(z, eqx.combine(d, rest)), (diff,), (t_diff,))
    return z, linear_solve(J, -t_r)
