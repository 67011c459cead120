"""Fixed-length equilibrium, linearization of A1-A8, natural frequencies, and the
paper's simplified closed-loop analysis (Eqs. 11-16).

Everything here is a pure function.  Physical inputs are SI (`Params`, L in m);
the returned matrices are nondimensional in the paper's variables (primes = d/dtheta,
frequencies per radian of theta, i.e. in units of the orbital rate).

* `equilibrium`     fixed-length equilibrium C1, C2 of A7/A8 (notes sec. 4) and the
                    end tensions EA eps(0), EA eps(1) [N].
* `linearize`       M, C, K (8x8, the paper's row scaling), the thrust-input matrix and
                    the first-order form, all by `jax.jacfwd` of `model.residual`.
* `absolute_forcing`  the constant right-hand side with q measured from alpha = pi, 0
                    (the form of Eqs. 11a-c).
* `linearize_vector_field`  (`jax.jacfwd` of the full `model.vector_field` (21x21), f).
* `natural_frequencies`     eigenvalues of the fixed-length linearization (`mode_table`).
* `paper_matrices`  Eqs. (11a), (11b), (11c), (12), (14) exactly as (re)printed.
* `closed_loop`     Eqs. (12)/(14)/(11c) with the thrust laws (13)/(15)/(16) substituted,
                    their eigenvalues and the paper's stability conditions.
* `quasi_steady_state`  the frozen state of an uncontrolled retrieval at given L, eta'.
* `ConstantRate`, `zero_gains`, `uncontrolled`, `fixed_length_system`: helpers to build
                    fixed-length / thrusters-off systems for `vector_field` and `simulate`.
"""

from __future__ import annotations

import math
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._control import Control, Gain, Gains, control_forces, nondimensional_thrusts
from ._dispatch import vector_field
from ._equations import end_strains, residual
from ._options import ModelOptions
from ._params import K_CONST, NDGroups, Params, nd_groups
from ._state import A1, A2, ALPHA, B1, B2, C1, C2, GAMMA
from ._system import System
from .schedules import AbstractSchedule

_PI2 = math.pi**2

OUT_OF_PLANE = (GAMMA, A1, A2)  # Eq. (11a): gamma, A1, A2 (u, along the orbit normal x)
IN_PLANE = (ALPHA, B1, B2)  # Eq. (11b): alpha, B1, B2 (w, along z)
LONGITUDINAL = (C1, C2)  # Eq. (11c) (C2 neglected there), A7/A8 in full
# the two blocks that decouple exactly at the nominal state alpha = pi, gamma = 0
BLOCK_OUT = OUT_OF_PLANE
BLOCK_IN = (ALPHA, B1, B2, C1, C2)


# ---- reference states and groups ---------------------------------------------------


class ConstantRate(AbstractSchedule):
    """Schedule with a constant eta' (any sign; 0 = fixed length).

    Unlike `schedules.Exponential` it admits eta' = 0, so one pytree structure serves both
    the fixed-length equilibria and frozen-retrieval linearizations.  Its nominal span is
    one orbit (2 pi rad).

    Attributes:
        eta_p: the constant eta' (nondimensional, per radian of theta).
        tunable_fields: ("eta_p",).
    """

    eta_p: float = 0.0
    tunable_fields: ClassVar[tuple[str, ...]] = ("eta_p",)

    def eta_prime(self, p: Params, theta, q, qd, eta):
        return jnp.asarray(self.eta_p) + 0.0 * eta

    def nominal_theta(self, p: Params):
        return jnp.asarray(2.0 * math.pi)


def zero_gains() -> Gains:
    """All thrust gains zero (K_c = 0, L_T = 0): the uncontrolled system.

    Returns:
        The zero `Gains`.
    """
    z = Gain()
    return Gains(z, z, z, z, z, z, z, K_c=0.0, L_T=0.0)


def uncontrolled() -> Control:
    """A `Control` whose thrusters never fire (L_on = 0 m) and whose gains are zero.

    Returns:
        The `Control`.
    """
    return Control(gains=zero_gains(), L_on=0.0)


def circular_groups(params: Params, L) -> NDGroups:
    """The groups of the fixed-length analysis: nu, omega_c^2, Omega^2 on a circular orbit.

    Circular: thetadot = omega, F = 0, G = 1.

    Args:
        params: the `Params`.
        L: unstretched length [m].

    Returns:
        The `NDGroups`.
    """
    return nd_groups(params, jnp.asarray(L, dtype=float), jnp.asarray(params.orbit_rate))


def equilibrium_from_groups(nd: NDGroups) -> tuple:
    """(C1, C2) of the fixed-length equilibrium from the groups (notes sec. 4).

    (A8) at alpha = pi, every other coordinate zero, eta' = 0, e = 0, P = 0:
        -(2/15) * 3 - (4/5) Omega^2 C2 = 0             =>  C2 = -1/(2 Omega^2)
    (A7): -(1 + nu/3) * 3 + omega_c^2 (C1 + C2) = 0    =>  C1 = 3(1 + nu/3)/omega_c^2 - C2
                                                          = (3/omega_c^2)(1 + nu/2).
    The centrifugal-plus-tidal bracket {(1+alpha')^2 c^2 gamma + gamma'^2 + (3 c^2 alpha
    c^2 gamma - 1) G} equals 3 there.

    Args:
        nd: the `NDGroups`.

    Returns:
        (C1, C2).
    """
    c2 = -0.5 / nd.Omega2
    c1 = 3.0 * (1.0 + nd.nu / 3.0) / nd.omega_c2 - c2
    return c1, c2


def nominal_state(c1=0.0, c2=0.0):
    """q at the nominal attitude alpha = pi, gamma = 0, no transverse displacement.

    Args:
        c1: C1 of the state.
        c2: C2 of the state.

    Returns:
        q (8,).
    """
    z = jnp.zeros(())
    c1 = jnp.asarray(c1, dtype=float)
    c2 = jnp.asarray(c2, dtype=float)
    return jnp.stack([jnp.pi + z, z, z, z, z, z, c1, c2])


def equilibrium(params: Params, L) -> dict:
    """Fixed-length equilibrium at an unstretched length (circular orbit, no drag).

    Args:
        params: the `Params`.
        L: unstretched length [m].

    Returns:
        A dict with
            C1, C2: the closed form of `equilibrium_from_groups` (A7/A8),
            q: the equilibrium q (8,) (alpha = pi),
            strain_shuttle, strain_subsatellite: eps(0) = C1, eps(1) = C1 + 3 C2
                (`model.end_strains` at zero transverse amplitude); eps(1) = 3/omega_c^2,
                i.e. 3 m_s L omega^2 / EA (the paper's C_1s),
            tension_shuttle, tension_subsatellite [N]: EA eps(0), EA eps(1),
            nu, omega_c, Omega, omega_1 = pi Omega sqrt(C1) (the "definitions" under
                Eq. 11).
    """
    nd = circular_groups(params, L)
    c1, c2 = equilibrium_from_groups(nd)
    q = nominal_state(c1, c2)
    eps0, eps1 = end_strains(q)
    return {
        "C1": c1,
        "C2": c2,
        "q": q,
        "strain_shuttle": eps0,
        "strain_subsatellite": eps1,
        "tension_shuttle": params.EA * eps0,
        "tension_subsatellite": params.EA * eps1,
        "nu": nd.nu,
        "omega_c": jnp.sqrt(nd.omega_c2),
        "Omega": jnp.sqrt(nd.Omega2),
        "omega_1": jnp.pi * jnp.sqrt(nd.Omega2 * c1),
    }


# ---- linearization of A1-A8 --------------------------------------------------------


class Linearization(NamedTuple):
    """Frozen-coefficient linearization of A1-A8 about (q_ref, qd_ref) at given eta', eta''.

    Second-order form (rows in the paper's scaling: A1, A2, A7 per m_s L^2 thetadot^2,
    A3-A6 per rho_t L^3 thetadot^2, A8 the modified C2 equation):

        M q'' + C (q' - qd_ref) + K (q - q_ref) = f + B (u - u_ref),

    with u = (T~_alpha, T~_gamma, T~_c) the nondimensional thrusts (Eq. 9) applied on top
    of the feedback law (if `gains` was given), qdd_ref the exact q'' at the reference and
    f = M qdd_ref.  (`absolute_forcing` gives the constant term with q measured from
    alpha = pi, 0 instead, e.g. -(2, 4k, 0) eta' of Eq. 11b.)  First-order form for
    x = (q - q_ref, q'):

        x' = A x + G (u - u_ref) + g,   A = [[0, I], [-M^-1 K, -M^-1 C]],
        G = [[0], [M^-1 B]],  g = (0, qdd_ref + M^-1 C qd_ref).

    The q''-rows of A are the Jacobian of `model.vector_field` at the reference (the
    Jacobians are taken at q'' = qdd_ref, so this holds away from equilibrium too).

    Attributes:
        M: (8, 8) d residual / d q''.
        C: (8, 8) d residual / d q'.
        K: (8, 8) d residual / d q.
        B: (8, 3) -d residual / d u (columns T~_alpha, T~_gamma, T~_c).
        f: (8,) constant right-hand side (= M qdd_ref).
        A: (16, 16) first-order matrix.
        G: (16, 3) first-order input matrix.
        g: (16,) first-order constant term.
        q_ref: (8,) reference coordinates.
        qd_ref: (8,) reference rates.
        qdd_ref: (8,) exact q'' at the reference.
        u_ref: (3,) feedback thrusts at the reference (0 without gains).
    """

    M: jax.Array  # (8, 8) d residual / d q''
    C: jax.Array  # (8, 8) d residual / d q'
    K: jax.Array  # (8, 8) d residual / d q
    B: jax.Array  # (8, 3) -d residual / d u  (columns T~_alpha, T~_gamma, T~_c)
    f: jax.Array  # (8,) constant right-hand side  (= M qdd_ref)
    A: jax.Array  # (16, 16) first-order matrix
    G: jax.Array  # (16, 3) first-order input matrix
    g: jax.Array  # (16,) first-order constant term
    q_ref: jax.Array  # (8,)
    qd_ref: jax.Array  # (8,)
    qdd_ref: jax.Array  # (8,)
    u_ref: jax.Array  # (3,) feedback thrusts at the reference (0 without gains)


def linearize(
    params: Params | None = None,
    L=None,
    *,
    eta_p=0.0,
    eta_pp=0.0,
    q_ref=None,
    qd_ref=None,
    nd: NDGroups | None = None,
    options: ModelOptions | None = None,
    gains: Gains | None = None,
) -> Linearization:
    """Linearize the full model A1-A8 by `jax.jacfwd` of `model.residual`.

    No aerodynamic forces (P = 0): the drag is negligible (notes sec. 4).  The core is
    jitted (one compilation per options / gains structure).

    Args:
        params: physical parameters; the groups are those of a circular orbit
            (`circular_groups`) unless `nd` is given.
        L: unstretched length [m].
        eta_p: eta' (frozen; 0 for a fixed length).
        eta_pp: eta'' (frozen; 0 for a fixed length).
        q_ref: reference coordinates (default: the fixed-length equilibrium of the
            groups, `equilibrium_from_groups`, at alpha = pi).
        qd_ref: reference rates (default zero).
        nd: `NDGroups` to use instead of those of (params, L); e.g. nu = 0 for the
            nu -> 0 limit of Eqs. (11)-(14) (A1-A8 are polynomial in nu and A8 is already
            divided by nu, so nu = 0 is admissible with Omega^2 chosen independently).
        options: `ModelOptions` (default: the corrected model).
        gains: if given, the thrust laws (13), (15), (16) (`control.nondimensional_thrusts`,
            unsaturated, with the Eq. 16 floor if L < L_T) are closed around the model, so
            M, C, K are closed-loop.  Requires eta' != 0 for gains with a 1/(-eta') part.

    Returns:
        The `Linearization`.
    """
    opt = options or ModelOptions()
    if nd is None:
        nd = circular_groups(params, L)
    nd = jax.tree.map(lambda x: jnp.asarray(x, dtype=float), nd)
    if q_ref is None:
        q_ref = nominal_state(*equilibrium_from_groups(nd))
    q_ref = jnp.asarray(q_ref, dtype=float)
    qd_ref = jnp.zeros(8) if qd_ref is None else jnp.asarray(qd_ref, dtype=float)
    if gains is not None:
        gains = jax.tree.map(lambda x: jnp.asarray(x, dtype=float), gains)
    args = (
        jnp.asarray(eta_p, dtype=float),
        jnp.asarray(eta_pp, dtype=float),
        jnp.asarray(1.0 if L is None else L, dtype=float),
    )
    return _linearize(nd, q_ref, qd_ref, *args, opt, gains)


@eqx.filter_jit
def _linearize(nd, q_ref, qd_ref, eta_p, eta_pp, L, opt, gains):
    omega_c = jnp.sqrt(nd.omega_c2)

    def feedback(q, qd):
        if gains is None:
            return jnp.zeros(3)
        return nondimensional_thrusts(gains, q, qd, eta_p, nd.nu, omega_c, L)

    def R(qdd, qd, q, u):
        T = u + feedback(q, qd)
        forces = control_forces(T, q, 1.0)  # Eq. 8 with T already nondimensional (Eq. 9)
        return residual(qdd, eta_pp, q, qd, eta_p, nd, forces, opt)

    u0 = jnp.zeros(3)
    z8 = jnp.zeros(8)
    M0 = jax.jacfwd(R, argnums=0)(z8, qd_ref, q_ref, u0)
    qdd_ref = jnp.linalg.solve(M0, -R(z8, qd_ref, q_ref, u0))  # R is affine in q''
    M, C, K, dRdu = jax.jacfwd(R, argnums=(0, 1, 2, 3))(qdd_ref, qd_ref, q_ref, u0)
    B = -dRdu
    f = M @ qdd_ref
    Minv_K = jnp.linalg.solve(M, K)
    Minv_C = jnp.linalg.solve(M, C)
    Minv_B = jnp.linalg.solve(M, B)
    eye, zero = jnp.eye(8), jnp.zeros((8, 8))
    A = jnp.block([[zero, eye], [-Minv_K, -Minv_C]])
    G = jnp.concatenate([jnp.zeros((8, 3)), Minv_B], axis=0)
    g = jnp.concatenate([z8, qdd_ref + Minv_C @ qd_ref])
    return Linearization(M, C, K, B, f, A, G, g, q_ref, qd_ref, qdd_ref, feedback(q_ref, qd_ref))


def absolute_forcing(lin: Linearization, q_datum=None):
    """Constant right-hand side with q measured from a datum instead of from q_ref.

    M q'' + C q' + K (q - q_datum) = f_abs + B (u - u_ref), f_abs = f + K (q_ref - q_datum)
    + C qd_ref.  With the default datum (alpha = pi, everything else 0) this is the form
    of Eqs. (11a-c): e.g. f_abs = -(2, 4k, 0) eta' on (alpha, B1, B2) and
    3 - (eta'' + eta'^2) on C1 for nu -> 0.

    Args:
        lin: the `Linearization`.
        q_datum: the datum q (8,) (default `nominal_state()`).

    Returns:
        f_abs (8,).
    """
    q_datum = nominal_state() if q_datum is None else jnp.asarray(q_datum, dtype=float)
    return lin.f + lin.K @ (lin.q_ref - q_datum) + lin.C @ lin.qd_ref


def fixed_length_system(params: Params, options: ModelOptions | None = None) -> System:
    """`System` for `vector_field` at fixed length L_initial, thrusters off.

    Args:
        params: the `Params`.
        options: `ModelOptions` (default: the corrected model).

    Returns:
        The `System` (uncontrolled, `ConstantRate(0.0)`).
    """
    return System(params, uncontrolled(), ConstantRate(0.0), options or ModelOptions())


def linearize_vector_field(sys: System, y, theta=0.0):
    """The Jacobian of the full vector field `model.vector_field` by `jax.jacfwd`.

    With control, drag and schedule as configured in `sys`.  Runs eagerly (compiling the
    nested forward-mode program is slow, see docs/performance.md on compile times; wrap
    in `jax.jit` for repeated calls).

    Args:
        sys: the `System`.
        y: the state (21,).
        theta: true anomaly [rad].

    Returns:
        (d f / d y (21x21), f (21,)).
    """

    def f(yy):
        v = vector_field(theta, yy, sys)
        return v, v

    return jax.jacfwd(f, has_aux=True)(jnp.asarray(y, dtype=float))


# ---- natural frequencies -----------------------------------------------------------

_MODE_GROUPS = {  # block, coordinate set, names in increasing frequency
    "pitch": (BLOCK_IN, (ALPHA,), ("pitch",)),
    "inplane": (BLOCK_IN, (B1, B2), ("inplane_1", "inplane_2")),
    "longitudinal": (BLOCK_IN, (C1, C2), ("longitudinal_1", "longitudinal_2")),
    "roll": (BLOCK_OUT, (GAMMA,), ("roll",)),
    "outofplane": (BLOCK_OUT, (A1, A2), ("outofplane_1", "outofplane_2")),
}


def block_eigen(lin: Linearization, block) -> tuple:
    """Eigenvalues and q-part eigenvectors of the first-order system restricted to a block.

    Args:
        lin: the `Linearization`.
        block: coordinate indices of the block (n of them).

    Returns:
        (eigenvalues (2n,), vectors (n, 2n)) as numpy arrays.
    """
    idx = np.asarray(block)
    n = len(idx)
    A = np.asarray(lin.A)
    sel = np.concatenate([idx, idx + 8])
    Ab = A[np.ix_(sel, sel)]
    lam, vec = np.linalg.eig(Ab)
    return lam, vec[:n]


def mode_table(lin: Linearization, coupling_tol: float = 1e-9) -> dict:
    """Frequencies of the eight modes of a linearization at the nominal attitude.

    The out-of-plane block (gamma, A1, A2) and the in-plane block (alpha, B1, B2, C1, C2)
    decouple exactly at alpha = pi, gamma = 0, so each block is solved separately (A1 ~ B1
    are nearly degenerate).  In a block each eigenpair (Im lambda > 0) is assigned to the
    group of its dominant eigenvector coordinate (all coordinates are displacements per
    unit L, so they compare directly); within a group the modes are ordered by frequency.

    Args:
        lin: the `Linearization`.
        coupling_tol: the largest cross-block entry of A, relative to max |A|, taken as
            decoupled.

    Returns:
        name -> eigenvalue (complex; frequency = Im, growth rate = Re, per radian of
        theta).

    Raises:
        ValueError: the blocks are coupled beyond `coupling_tol`, or a group does not get
            the number of modes it should.
    """
    A = np.asarray(lin.A)
    out_i = np.concatenate([np.asarray(BLOCK_OUT), np.asarray(BLOCK_OUT) + 8])
    in_i = np.concatenate([np.asarray(BLOCK_IN), np.asarray(BLOCK_IN) + 8])
    cross = max(np.abs(A[np.ix_(out_i, in_i)]).max(), np.abs(A[np.ix_(in_i, out_i)]).max())
    if cross > coupling_tol * np.abs(A).max():
        raise ValueError(f"in-plane and out-of-plane blocks are coupled (|A_io| = {cross:.3g})")
    result = {}
    for block in (BLOCK_IN, BLOCK_OUT):
        lam, vec = block_eigen(lin, block)
        keep = lam.imag > 0
        lam, vec = lam[keep], vec[:, keep]
        dominant = np.asarray(block)[np.argmax(np.abs(vec), axis=0)]
        for _, (blk, coords, names) in _MODE_GROUPS.items():
            if blk != block:
                continue
            mine = np.isin(dominant, coords)
            sel = lam[mine][np.argsort(lam[mine].imag)]
            if len(sel) != len(names):
                raise ValueError(f"mode identification failed for {names}: got {len(sel)}")
            result.update(dict(zip(names, sel, strict=True)))
    return result


def natural_frequencies(params: Params, L, options: ModelOptions | None = None) -> dict:
    """Natural frequencies of the fixed-length model linearized at its equilibrium.

    In units per radian of theta (= units of the orbital rate), at `equilibrium` with
    eta' = 0, e = 0.

    Keys: pitch (~ sqrt 3), roll (~ 2), inplane_1/2 (B, z axis; ~ pi Omega sqrt C1 and
    ~ twice that), outofplane_1/2 (A, x axis = orbit normal; same), longitudinal_1
    (~ omega_c / sqrt(1 + nu/3)) and longitudinal_2 (the stiff C2 mode, ~ sqrt(10.5) Omega
    as nu -> 0).  The eigenvalues of the undamped fixed-length system are purely
    imaginary; the frequency is |Im lambda|.  See `mode_table`.

    Args:
        params: the `Params`.
        L: unstretched length [m].
        options: `ModelOptions` (default: the corrected model).

    Returns:
        name -> frequency (float) for the keys above.

    Raises:
        ValueError: from `mode_table`.
    """
    lin = linearize(params, L, options=options)
    return {k: float(v.imag) for k, v in mode_table(lin).items()}


def longitudinal_pencil(nu, omega_c, Omega) -> np.ndarray:
    """The two frequencies of the A7/A8 pair alone (notes sec. 4).

    M = [[1 + nu/3, 1 + nu/5], [2/15, 2/35]], K = [[omega_c^2, omega_c^2], [0, -4/5 Omega^2]],
    det(K - w^2 M) = 0.

    Args:
        nu: the mass ratio.
        omega_c: the longitudinal frequency omega_c.
        Omega: the tether frequency Omega.

    Returns:
        The two frequencies w, sorted ascending (numpy (2,)).
    """
    Mm = np.array([[1 + nu / 3, 1 + nu / 5], [2 / 15, 2 / 35]], float)
    Kk = np.array([[omega_c**2, omega_c**2], [0.0, -0.8 * Omega**2]], float)
    w2 = np.linalg.eigvals(np.linalg.solve(Mm, Kk))
    return np.sort(np.sqrt(np.real(w2)))


# ---- the paper's simplified equations (11)-(16) ------------------------------------


def paper_matrices(eta_p, omega_1, omega_c, eta_pp=0.0, coupling_83_times_eta=True) -> dict:
    """Eqs. (11a), (11b), (11c), (12), (14) as numpy arrays (k = sqrt 2 / pi).

    (11a)  M_a (g, A1, A2)'' + C_a (.)' + K_a (.) = b_a T~_gamma,   b_a = (-1, 0, 0)
    (11b)  M_b (a, B1, B2)'' + C_b (.)' + K_b (.) = b_b T~_alpha + f_b,
           b_b = (1, 0, 0), f_b = -(2, 4k, 0) eta'
    (11c)  C1'' + 2 eta' C1' + omega_c^2 C1 = T~_c + [3 - (eta'' + eta'^2)]
    (12)   = M_a^-1 (11a): C~_a, K~_a = diag(4, w1^2, 4 w1^2), b~_a = (-1, -k, k/2)
    (14)   = M_b^-1 (11b): C~_b (row 3 [k eta', 8/3 eta', 3 eta'] reconstructed),
           K~_b = diag(3, w1^2, 4 w1^2), b~_b = (1, -k, k/2), f~_b = -(2, 2k, k) eta'
    The A1'<->A2' (B1'<->B2') coupling is +-(8/3) eta' (corrected, notes sec. 1) or the
    printed constant +-8/3 when `coupling_83_times_eta` is False.

    Args:
        eta_p: eta'.
        omega_1: omega_1 = pi Omega sqrt(C1).
        omega_c: the longitudinal frequency omega_c.
        eta_pp: eta''.
        coupling_83_times_eta: the corrected (True) or printed (False) coupling.

    Returns:
        A dict keyed "11a", "11b", "11c", "12", "14", each a dict of "M", "C", "K", "b"
        and, where present, "f".
    """
    k = K_CONST
    e = float(eta_p)
    w2 = float(omega_1) ** 2
    c83 = 8.0 / 3.0 * (e if coupling_83_times_eta else 1.0)
    Ma = np.array([[1, 0, 0], [-k, 1, 0], [k / 2, 0, 1]], float)
    Ca = np.array([[2 * e, 0, 0], [-4 * k * e, 3 * e, -c83], [0, c83, 3 * e]], float)
    Ka = np.array([[4, 0, 0], [-4 * k, w2, 0], [2 * k, 0, 4 * w2]], float)
    Mb = np.array([[1, 0, 0], [k, 1, 0], [-k / 2, 0, 1]], float)
    Cb = np.array([[2 * e, 0, 0], [4 * k * e, 3 * e, -c83], [0, c83, 3 * e]], float)
    Kb = np.array([[3, 0, 0], [3 * k, w2, 0], [-3 * k / 2, 0, 4 * w2]], float)
    Ct_a = np.array([[2 * e, 0, 0], [-2 * k * e, 3 * e, -c83], [-k * e, c83, 3 * e]], float)
    Ct_b = np.array([[2 * e, 0, 0], [2 * k * e, 3 * e, -c83], [k * e, c83, 3 * e]], float)
    return {
        "11a": {"M": Ma, "C": Ca, "K": Ka, "b": np.array([-1.0, 0, 0])},
        "11b": {
            "M": Mb,
            "C": Cb,
            "K": Kb,
            "b": np.array([1.0, 0, 0]),
            "f": -np.array([2.0, 4 * k, 0]) * e,
        },
        "11c": {
            "M": 1.0,
            "C": 2 * e,
            "K": float(omega_c) ** 2,
            "b": 1.0,
            "f": 3.0 - (float(eta_pp) + e**2),
        },
        "12": {"C": Ct_a, "K": np.diag([4.0, w2, 4 * w2]), "b": np.array([-1.0, -k, k / 2])},
        "14": {
            "C": Ct_b,
            "K": np.diag([3.0, w2, 4 * w2]),
            "b": np.array([1.0, -k, k / 2]),
            "f": -np.array([2.0, 2 * k, k]) * e,
        },
    }


def _first_order(C, K):
    n = K.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)], [-K, -C]])


def closed_loop(
    gains: Gains, eta_p, omega_1, omega_c, nu=0.0, *, coupling_83_times_eta=True
) -> dict:
    """The simplified closed loop: Eqs. (12), (14), (11c) with Eqs. (13), (15), (16).

    Thrusts (gains evaluated at nu, eta' and gamma = 0, i.e. c^2 gamma = 1):
        T~_gamma = (-K_g g' - K_A1 A1' + K_A2 A2') eta' = g_a . q_a'       (13)
        T~_alpha = (K_0 + K_a a' - K_B1 B1' + K_B2 B2') eta'                (15)
        T~_c     = -K_c omega_c (C1' + C2'),  C2 neglected as in (11c)      (16)
    so (12) becomes q'' + (C~_a - b~_a g_a^T) q' + K~_a q = 0, (14) likewise with the
    constant K_0 eta' b~_b - (2, 2k, k) eta', and (11c)
    C1'' + (2 eta' + K_c omega_c) C1' + omega_c^2 C1 = 3 - eta'^2 (+ floor).
    The diagonal closed-loop damping is (2 - K_g) eta', (3 - k K_A1) eta',
    (3 - k K_A2 / 2) eta' (and alike in plane): with eta' < 0 the paper's conditions
    K_g > 2, K_A1 > 3/k, K_A2 > 6/k, K_a > 2, K_B1 > 3/k, K_B2 > 6/k, K_c omega_c + 2 eta' > 0.
    Only the last is an exact stability boundary (a scalar oscillator).  The others are
    first-order (diagonal-damping) conditions: the off-diagonal damping of the coupled
    3x3 systems (the skew +-(8/3) eta' and the rank-one feedback b~ g^T) moves the true
    boundary by O((eta' K / omega_1)^2): small at short lengths, large at 100 km (the
    shifted crossings are in docs/model.md, "the paper's gain conditions are first-order",
    and pinned by tests/test_linear.py).  `eigenvalues` / `max_real` give the true answer
    for these matrices.

    Args:
        gains: the `Gains`.
        eta_p: eta'.
        omega_1: omega_1 = pi Omega sqrt(C1).
        omega_c: the longitudinal frequency omega_c.
        nu: the mass ratio at which the gains are evaluated.
        coupling_83_times_eta: the corrected (True) or printed (False) coupling.

    Returns:
        A dict with
            out_of_plane, in_plane: {"C", "K", "b", "A" (6x6 first order), "eigenvalues",
                "max_real"} (in_plane also "f", the constant forcing),
            longitudinal: {"A" (2x2), "eigenvalues", "max_real", "damping"},
            gains: the evaluated gains, conditions: {name: bool}, stable: all conditions.
    """
    k = K_CONST
    e = float(eta_p)
    P = paper_matrices(e, omega_1, omega_c, coupling_83_times_eta=coupling_83_times_eta)
    names = ("K_gamma", "K_A1", "K_A2", "K_0", "K_alpha", "K_B1", "K_B2")
    G = {n: float(getattr(gains, n)(nu, e, 0.0)) for n in names}
    G["K_c"] = float(gains.K_c)

    out = {}
    g_a = e * np.array([-G["K_gamma"], -G["K_A1"], G["K_A2"]])
    C_a = P["12"]["C"] - np.outer(P["12"]["b"], g_a)
    A_a = _first_order(C_a, P["12"]["K"])
    g_b = e * np.array([G["K_alpha"], -G["K_B1"], G["K_B2"]])
    C_b = P["14"]["C"] - np.outer(P["14"]["b"], g_b)
    A_b = _first_order(C_b, P["14"]["K"])
    f_b = P["14"]["b"] * G["K_0"] * e + P["14"]["f"]
    for name, Cm, Km, b, A in (
        ("out_of_plane", C_a, P["12"]["K"], P["12"]["b"], A_a),
        ("in_plane", C_b, P["14"]["K"], P["14"]["b"], A_b),
    ):
        lam = np.linalg.eigvals(A)
        out[name] = {
            "C": Cm,
            "K": Km,
            "b": b,
            "A": A,
            "eigenvalues": lam,
            "max_real": float(lam.real.max()),
        }
    out["in_plane"]["f"] = f_b
    d_c = 2 * e + G["K_c"] * float(omega_c)
    A_c = np.array([[0.0, 1.0], [-(float(omega_c) ** 2), -d_c]])
    lam_c = np.linalg.eigvals(A_c)
    out["longitudinal"] = {
        "A": A_c,
        "eigenvalues": lam_c,
        "max_real": float(lam_c.real.max()),
        "damping": d_c,
    }
    conditions = {
        "K_gamma > 2": G["K_gamma"] > 2.0,
        "K_A1 > 3/k": G["K_A1"] > 3.0 / k,
        "K_A2 > 6/k": G["K_A2"] > 6.0 / k,
        "K_alpha > 2": G["K_alpha"] > 2.0,
        "K_B1 > 3/k": G["K_B1"] > 3.0 / k,
        "K_B2 > 6/k": G["K_B2"] > 6.0 / k,
        "K_c omega_c + 2 eta' > 0": d_c > 0.0,
    }
    out["gains"] = G
    out["conditions"] = conditions
    out["stable"] = all(conditions.values())
    return out


# ---- frozen quasi-steady retrieval state -------------------------------------------


def quasi_steady_state(params: Params, L, eta_p, *, eta_pp=0.0, options=None, iterations: int = 12):
    """q with q' = q'' = 0 that solves A1-A8 at frozen L [m], eta', eta'' (no thrust, e = 0).

    During an uncontrolled retrieval this is the state the motion oscillates about: the
    pitch offset that balances the Coriolis forcing -- from A1 with all rates zero,
        (3/2) sin(2 (alpha - pi)) (1 + nu/3) = -2 eta' (1 + nu/2) - 2 eta' (C1 + C2)
                                               - 6 nu eta' (C1/3 + C2/5) + O(k nu B eta'^2),
    i.e. alpha - pi ~ -2 eta'/3 (Eq. 11b) for nu -> 0 and small offsets --, the in-plane
    B offsets forced by 4k eta' (A5), and C1, C2 from A7/A8.  Newton iteration (fixed
    count, traceable: jit/vmap over L are fine) from the fixed-length equilibrium with
    alpha - pi = -2 eta'/3.

    Args:
        params: the `Params`.
        L: frozen unstretched length [m].
        eta_p: frozen eta'.
        eta_pp: frozen eta''.
        options: `ModelOptions` (default: the corrected model).
        iterations: the number of Newton steps.

    Returns:
        q (8,).
    """
    opt = options or ModelOptions()
    nd = circular_groups(params, L)
    c1, c2 = equilibrium_from_groups(nd)
    eta_p = jnp.asarray(eta_p, dtype=float)
    q = nominal_state(c1, c2).at[ALPHA].add(-2.0 * eta_p / 3.0)
    z8 = jnp.zeros(8)

    def r(q):
        return residual(z8, eta_pp, q, z8, eta_p, nd, z8, opt)

    def step(_, q):
        return q - jnp.linalg.solve(jax.jacfwd(r)(q), r(q))

    return jax.lax.fori_loop(0, iterations, step, q)
