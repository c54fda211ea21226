"""Tests of jaxplat.structure.modal and jaxplat.kernels.linalg's eigen-solvers: the platform's modes against
SciPy and Table 3, degenerate-safe derivatives (DESIGN.md 3) and the four-fold symmetry.

Accuracy note.  The constrained model's spectrum spans omega^2 = 8.4e4 .. 1.9e13
(rad/s)^2.  A float64 solver of ``K phi = w M phi`` reduced by a Cholesky factor of M
(``scipy.linalg.eigh(K, M)``, ``linalg.generalized_eigh``) has absolute eigenvalue errors
~ eps * w_max, i.e. a *relative* error ~1e-8 on the 46 Hz rock modes.  The inverted
problem ``M x = mu K x``, ``w = 1 / mu`` (what ``modal.modes`` solves, through
``linalg.generalized_eigh_lowest``; and what the references here solve with SciPy) has
errors ~ eps * w / w_min instead: full accuracy on the low modes, ~1e-8 on the highest.
"""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from jaxplat.design import paper_design
from jaxplat.kernels import linalg
from jaxplat.kernels.linalg import generalized_eigh, sym_eigh
from jaxplat.structure import modal
from jaxplat.structure.constraints import constrained_matrices

#: physical clusters of the lowest six modes: rock pair, vertical, torsion, horizontal pair
CLUSTERS = ((0, 2), (2, 3), (3, 4), (4, 6))


# ----------------------------------------------------------------------------- helpers

_constrained = jax.jit(lambda d: constrained_matrices(d)[:2])


def reference_modes(design, n=6):
    """Lowest n (omega^2, mass-normalised phi) by SciPy on the inverted problem (see module doc)."""
    K, M = (np.asarray(x) for x in _constrained(design))
    N = K.shape[0]
    mu, v = sl.eigh(M, K, subset_by_index=[N - n, N - 1])
    mu, v = mu[::-1], v[:, ::-1]
    phi = v / np.sqrt(np.einsum("ij,ik,kj->j", v, M, v))
    return 1.0 / mu, phi, K, M


def broken_design():
    """Symmetry broken: folded beam 0's radius +3 %, element 5's width +5 %, and the PZT pair
    on beam 5 covering [0.1, 0.9] (an interior point for the coverage variables)."""
    d = paper_design()
    g, s, p = d.geometry, d.sections, d.piezo
    return d.replace(
        geometry=dataclasses.replace(g, radius=g.radius.at[0].mul(1.03)),
        sections=dataclasses.replace(s, width=s.width.at[4].mul(1.05)),
        piezo=dataclasses.replace(p, start=p.start.at[0].set(0.1), extent=p.extent.at[0].set(0.8)),
    )


def rotate_design(d, s=1):
    """The design rotated by s * 90 deg about z: folded beam k's data moved to beam k + s."""
    g, sec, p = d.geometry, d.sections, d.piezo

    def r4(x):
        return jnp.roll(x, s, axis=0)

    def rel(x):  # elements 1+k, 5+k, ..., 17+k belong to folded beam k
        return jnp.roll(x.reshape(5, 4), s, axis=1).reshape(20)

    def rpz(x):  # pairs on beams (5, 6, 7, 8, 13, 14, 15, 16)
        return jnp.roll(x.reshape(2, 4), s, axis=1).reshape(8)

    return d.replace(
        geometry=dataclasses.replace(
            g, radius=r4(g.radius), fold_angle=r4(g.fold_angle),
            vertical_lengths=r4(g.vertical_lengths), horizontal_lengths=r4(g.horizontal_lengths)),
        sections=dataclasses.replace(sec, width=rel(sec.width), thickness=rel(sec.thickness)),
        piezo=dataclasses.replace(p, thickness=rpz(p.thickness), start=rpz(p.start),
                                  extent=rpz(p.extent)),
    )


@pytest.fixture(scope="module")
def paper():
    d = paper_design()
    return d, modal.modes(d)


# --------------------------------------------------------------- modes vs SciPy, Table 3


def test_modes_match_scipy(paper):
    d, m = paper
    K, M = np.asarray(m.K), np.asarray(m.M)
    lam, phi = np.asarray(m.omega2), np.asarray(m.phi)
    assert K.shape == M.shape == (102, 102) and phi.shape == (102, 102)
    assert m.cmap.n_dof == 102
    # the low modes against SciPy's accurate (inverted) solve: 1e-10 relative (measured 2e-12)
    w_ref, phi_ref, _, _ = reference_modes(d, 20)
    np.testing.assert_allclose(lam[:20], w_ref, rtol=1e-10)
    np.testing.assert_allclose(lam[:6], w_ref[:6], rtol=1e-12)  # measured 3e-15
    # every mode against scipy.linalg.eigh(K, M): within both solvers' error (measured 1.4e-8)
    w_sc, v_sc = sl.eigh(K, M)
    np.testing.assert_allclose(lam, w_sc, rtol=1e-7)
    # mode shapes up to sign / rotation inside a cluster: compare the cluster projectors
    for a, b in CLUSTERS:
        for other in (v_sc, phi_ref):
            P1 = phi[:, a:b] @ phi[:, a:b].T
            P2 = other[:, a:b] @ other[:, a:b].T
            assert np.abs(P1 - P2).max() < 1e-6 * np.abs(P2).max(), (a, b)
    # eigen-residual of the low modes, relative to the terms' size
    res = K @ phi[:, :20] - M @ phi[:, :20] * lam[None, :20]
    assert np.abs(res).max() < 1e-9 * np.abs(K @ phi[:, :20]).max()


def test_mass_normalised_and_k_orthogonal(paper):
    _, m = paper
    K, M = np.asarray(m.K), np.asarray(m.M)
    lam, phi = np.asarray(m.omega2), np.asarray(m.phi)
    assert np.all(np.diff(lam) >= 0)
    mt = phi.T @ M @ phi
    np.testing.assert_allclose(mt[:20, :20], np.eye(20), rtol=0, atol=1e-10)  # measured 2e-12
    np.testing.assert_allclose(mt, np.eye(102), rtol=0, atol=1e-7)  # high modes: 7e-9
    kt = phi.T @ K @ phi
    s = np.sqrt(lam)
    assert np.abs(kt / np.outer(s, s) - np.eye(102)).max() < 1e-9  # measured 3.6e-12
    # the full shapes satisfy the constraints: clamped nodes 22-25 do not move
    full = np.asarray(m.full_shapes())
    assert full.shape == (150, 102)
    assert np.all(full[6 * 21:] == 0)
    # truncation keeps the lowest modes
    m6 = modal.modes(paper_design(), n_modes=6)
    assert m6.omega2.shape == (6,) and m6.phi.shape == (102, 6)
    np.testing.assert_allclose(m6.omega2, lam[:6], rtol=1e-12)


def test_table3_frequencies_and_kinds(paper):
    d, m = paper
    f = np.asarray(m.frequencies_hz[:6])
    ref = np.asarray(modal.PAPER_TABLE3_EQUATION)
    np.testing.assert_allclose(f, ref, rtol=0.01)
    np.testing.assert_allclose(f, ref, rtol=0.005)
    np.testing.assert_allclose(np.asarray(modal.frequencies_hz(d, 6)), f, rtol=1e-12)
    assert modal.classify_modes(m, d)[:6] == modal.PAPER_MODE_KINDS
    assert modal.classify_modes(m, d)[:6] == ("rock", "rock", "vertical", "torsion",
                                              "horizontal", "horizontal")
    # node-1 energy shares are a partition of unity
    e = np.asarray(modal.node1_participation(m, d))
    np.testing.assert_allclose(e.sum(axis=1), 1.0, rtol=1e-12)


def test_pairs_degenerate_at_symmetric_design(paper):
    d, m = paper
    lam = np.asarray(m.omega2)
    for a in (0, 4):  # measured splits 1.8e-13 (rock) and 1.1e-13 (horizontal)
        assert abs(lam[a + 1] - lam[a]) / lam[a] < 1e-8
        assert abs(lam[a + 1] - lam[a]) / lam[a] < 1e-11
    w_ref = reference_modes(d)[0]
    for a in (0, 4):
        assert abs(w_ref[a + 1] - w_ref[a]) / w_ref[a] < 1e-11
    # the non-degenerate neighbours are far apart
    assert lam[2] / lam[1] > 2 and lam[4] / lam[3] > 2
    assert modal.cluster_safe_count(lam, 1) == 2 and modal.cluster_safe_count(lam, 5) == 6
    assert modal.cluster_safe_count(lam, 3) == 3
    # a broken design splits the pairs
    w_b = reference_modes(broken_design())[0]
    assert abs(w_b[1] - w_b[0]) / w_b[0] > 1e-4 and abs(w_b[5] - w_b[4]) / w_b[4] > 1e-4


# ------------------------------------------------------- sym_eigh: degenerate-safe JVP


def _cluster_functions(eig):
    def f(a):
        w, v = eig(a)
        return v[:, :2] @ v[:, :2].T, jnp.sum(w[:2])
    return f


def _repeated_matrix(seed=0):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    a = q @ np.diag([1.0, 1.0, 2.0, 3.0, 5.0]) @ q.T
    da = rng.normal(size=(5, 5))
    return jnp.asarray(0.5 * (a + a.T)), jnp.asarray(da + da.T)


def _fd(f, a, da, h=1e-6):
    fp, fm = f(a + h * da), f(a - h * da)
    return jax.tree_util.tree_map(lambda x, y: (np.asarray(x) - np.asarray(y)) / (2 * h), fp, fm)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sym_eigh_jvp_at_repeated_eigenvalue(seed):
    a, da = _repeated_matrix(seed)
    f = _cluster_functions(sym_eigh)
    (p, s), (dp, ds) = jax.jvp(f, (a,), (da,))
    fd_p, fd_s = _fd(f, a, da)
    assert np.all(np.isfinite(dp)) and np.isfinite(ds)
    np.testing.assert_allclose(dp, fd_p, atol=1e-8)
    assert float(ds) == pytest.approx(fd_s, rel=1e-8)
    # reverse mode (transposed JVP) agrees and is finite
    c = jnp.asarray(np.random.default_rng(seed + 10).normal(size=(5, 5)))
    g = jax.grad(lambda x: jnp.sum(f(x)[0] * c) + f(x)[1])(a)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(jnp.sum(g * da), np.sum(fd_p * np.asarray(c)) + fd_s, rtol=1e-7)
    # the primal agrees with jnp.linalg.eigh
    w0, v0 = jnp.linalg.eigh(a)
    w1, v1 = sym_eigh(a)
    np.testing.assert_array_equal(w0, w1)
    np.testing.assert_allclose(v1 @ jnp.diag(w1) @ v1.T, a, atol=1e-13)


def test_stock_eigh_at_repeated_eigenvalue_regression_check():
    """Documents why sym_eigh exists: JAX's stock rule is NaN (exact tie) or wrong (near tie).

    A regression check on JAX, not a requirement: if JAX ever fixes it, this only warns.
    """
    a = jnp.diag(jnp.array([1.0, 1.0, 2.0, 3.0]))
    rng = np.random.default_rng(3)
    da = rng.normal(size=(4, 4))
    da = jnp.asarray(da + da.T)
    _, (dp_custom, _) = jax.jvp(_cluster_functions(sym_eigh), (a,), (da,))
    assert np.all(np.isfinite(dp_custom))
    np.testing.assert_allclose(dp_custom, _fd(_cluster_functions(sym_eigh), a, da)[0], atol=1e-8)
    _, (dp_stock, _) = jax.jvp(_cluster_functions(jnp.linalg.eigh), (a,), (da,))
    if np.all(np.isfinite(dp_stock)):
        warnings.warn("jnp.linalg.eigh's derivative is finite at an exact tie now", stacklevel=1)
    # near (rounding-level) tie: stock is finite but wrong, custom is right
    b, db = _repeated_matrix(0)
    _, (dq_stock, _) = jax.jvp(_cluster_functions(jnp.linalg.eigh), (b,), (db,))
    fd_q = _fd(_cluster_functions(sym_eigh), b, db)[0]
    if np.all(np.isfinite(dq_stock)) and np.abs(dq_stock - fd_q).max() < 1e-6:
        warnings.warn("jnp.linalg.eigh's projector derivative is right at a near tie now",
                      stacklevel=1)


def test_sym_eigh_separated_small_eigenvalues_next_to_a_large_one():
    a = jnp.diag(jnp.array([1.0, 2.0, 1e9]))
    e = jnp.zeros((3, 3)).at[0, 1].set(1.0).at[1, 0].set(1.0)

    def p0(x):
        _, v = sym_eigh(x)
        return jnp.outer(v[:, 0], v[:, 0])

    _, dp = jax.jvp(p0, (a,), (e,))
    exact = -np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # -(e0 e1' + e1 e0')
    np.testing.assert_allclose(dp, exact, atol=1e-12)


def _repeated_generalized_pair(seed=0, n=5):
    """(k, m, dk, dm) with generalised eigenvalues (1, 1, 2, 3, 5): an exact repeated pair."""
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(n, n))
    m = y @ y.T + n * np.eye(n)
    chol = np.linalg.cholesky(m)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    k = chol @ q @ np.diag([1.0, 1.0, 2.0, 3.0, 5.0]) @ q.T @ chol.T
    dk, dm = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    return 0.5 * (k + k.T), m, dk + dk.T, 0.1 * (dm + dm.T)


def _pair_projector_jvp(solver, seed):
    k, m, dk, dm = _repeated_generalized_pair(seed)

    def f(k, m):
        lam, phi = solver(k, m)
        return phi[:, :2] @ phi[:, :2].T, lam[0] + lam[1]

    def ref(k, m):
        w, v = sl.eigh(k, m)
        return v[:, :2] @ v[:, :2].T, w[0] + w[1]

    h = 1e-6
    fd = [(x - y) / (2 * h) for x, y in zip(ref(k + h * dk, m + h * dm),
                                            ref(k - h * dk, m - h * dm), strict=True)]
    _, (dp, ds) = jax.jvp(f, (jnp.asarray(k), jnp.asarray(m)), (jnp.asarray(dk), jnp.asarray(dm)))
    assert np.all(np.isfinite(dp))
    assert float(ds) == pytest.approx(fd[1], rel=1e-7)
    np.testing.assert_allclose(dp, fd[0], atol=1e-8 * np.abs(fd[0]).max() + 1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_generalized_eigh_projector_jvp_at_repeated_eigenvalue(seed):
    _pair_projector_jvp(generalized_eigh, seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_generalized_eigh_lowest_projector_jvp_at_repeated_eigenvalue(seed):
    _pair_projector_jvp(linalg.generalized_eigh_lowest, seed)


def test_generalized_eigh_matches_scipy_on_random_pair():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(8, 8))
    k = x @ x.T + 0.1 * np.eye(8)
    y = rng.normal(size=(8, 8))
    m = y @ y.T + 8 * np.eye(8)
    lam, phi = jax.jit(generalized_eigh)(jnp.asarray(k), jnp.asarray(m))
    np.testing.assert_allclose(lam, sl.eigh(k, m, eigvals_only=True), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(phi).T @ m @ np.asarray(phi), np.eye(8), atol=1e-12)
    np.testing.assert_allclose(k @ phi, m @ phi * lam[None, :], atol=1e-11)
    lam2, phi2 = jax.jit(linalg.generalized_eigh_lowest)(jnp.asarray(k), jnp.asarray(m))
    np.testing.assert_allclose(lam2, lam, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(phi2).T @ m @ np.asarray(phi2), np.eye(8), atol=1e-12)
    np.testing.assert_allclose(np.abs(np.asarray(phi2).T @ m @ np.asarray(phi)), np.eye(8),
                               atol=1e-8)
    # a stiffness that is not positive definite is reported as NaN, as documented
    k_bad = k - (np.linalg.eigvalsh(k)[0] + 1.0) * np.eye(8)
    lam3, _ = linalg.generalized_eigh_lowest(jnp.asarray(k_bad), jnp.asarray(m))
    assert not np.all(np.isfinite(np.asarray(lam3)))


# ------------------------------------------- design gradients vs finite differences

_RNG = np.random.default_rng(2024)
_N_RED = 102
_NODE1 = np.arange(6)  # node 1's DOF come first in the reduced vector (ConstraintMap)
#: a fixed load at node 1 (forces and moments) and a fixed displacement field
_F = np.zeros(_N_RED)
_F[_NODE1] = _RNG.normal(size=6)
_G = _RNG.normal(size=_N_RED)


def _quantities(w2, phi, M, subspaces):
    """Cluster eigenvalue sums, the six eigenvalues, and two subspace-invariant participations
    per subspace: sum_i (phi_i' f)^2 (node-1 load f) and sum_i (phi_i' M g)^2."""
    p = phi.T @ _F
    r = phi.T @ (M @ _G)
    out = [sum(w2[a:b]) for a, b in CLUSTERS] + [w2[i] for i in range(6)]
    out += [sum(p[a:b] ** 2) for a, b in subspaces] + [sum(r[a:b] ** 2) for a, b in subspaces]
    return out


#: the physical subspaces, and the rock + vertical union.  (Before modal.modes moved to the
#: inverted problem, sym_eigh's global tolerance merged the rock pair with the vertical mode
#: and the rock-pair-only subspaces got wrong derivatives; they are checked separately.)
SAFE_SUBSPACES = ((0, 3), (3, 4), (4, 6))
ROCK_VERTICAL_SUBSPACES = ((0, 2), (2, 3))
ALL_SUBSPACES = SAFE_SUBSPACES + ROCK_VERTICAL_SUBSPACES
_NS = len(ALL_SUBSPACES)
_N_EIG = len(CLUSTERS) + 6
#: indices into the quantity vector: cluster sums, single eigenvalues, participations.
#: A single eigenvalue inside an exactly degenerate pair has no derivative; in the broken
#: design the horizontal pair is split by only 9e-4 (relative), which makes its single
#: eigenvalues too curved for a central difference at the step used, so they are left out.
EIG_Q = {"symmetric": [0, 1, 2, 3, 6, 7], "broken": [0, 1, 2, 3, 4, 5, 6, 7]}
SUBSPACE_Q = [_N_EIG + i for i in range(3)] + [_N_EIG + _NS + i for i in range(3)]
ROCK_VERTICAL_Q = [_N_EIG + i for i in (3, 4)] + [_N_EIG + _NS + i for i in (3, 4)]


def _q(design):
    m = modal.modes(design, n_modes=6)
    return jnp.stack(_quantities(m.omega2, m.phi, m.M, ALL_SUBSPACES))


_jac = jax.jit(jax.jacrev(_q))


def _q_ref(design):
    w2, phi, _, M = reference_modes(design)
    return np.array(_quantities(w2, phi, M, ALL_SUBSPACES))


def _fd_table(design, rel_step=3e-4, richardson=True, floor_frac=0.03):
    """Compare _jac(design) with central differences of the reference, leaf by leaf.

    Every leaf of the Design is visited; for array leaves the first and last entries (and
    the broken entries).  Entries at the piezo coverage clip (start = 0 or start + extent = 1)
    are kinks of the model and are skipped.  Returns {(leaf, index): scaled error per
    quantity}, the scaled error being ``|ad - fd| / (|fd| + floor_frac |q| / |x|)``; a bound
    of 1e-5 on it means 1e-5 relative on every derivative whose normalised sensitivity
    |x/q dq/dx| exceeds floor_frac, and 3e-7 absolute (normalised) on the rest.

    Step: Richardson-extrapolated central differences at 3e-4 relative (truncation ~h^4).
    Plain central differences at 1e-6 were tried: the reference quantities carry ~1e-12
    relative noise (the torsion participation, through the assembly), which a 1e-6 step
    turns into 1e-6 normalised errors -- larger than what is being tested.
    """
    q0 = _q_ref(design)
    grads = jax.tree_util.tree_leaves(_jac(design))
    leaves, treedef = jax.tree_util.tree_flatten_with_path(design)
    values = [np.asarray(x) for _, x in leaves]
    start, extent = np.asarray(design.piezo.start), np.asarray(design.piezo.extent)
    at_clip = (start <= 0) | (start + extent >= 1)
    table = {}
    for k, (path, _) in enumerate(leaves):
        name = jax.tree_util.keystr(path)
        x = values[k]
        gk = np.asarray(grads[k])
        assert gk.shape == (q0.size,) + x.shape, name
        assert np.all(np.isfinite(gk)), name
        idxs = {()} if x.ndim == 0 else {np.unravel_index(i, x.shape) for i in (0, x.size - 1)}
        if name in (".geometry.radius", ".geometry.fold_angle"):
            idxs |= {(1,)}
        if name in (".sections.width", ".sections.thickness", ".piezo.start", ".piezo.extent"):
            idxs |= {(4,)}
        for idx in sorted(idxs):
            if name in (".piezo.start", ".piezo.extent") and at_clip[idx]:
                table[name, idx] = None
                continue
            h = rel_step * abs(x[idx]) if x[idx] != 0 else 1e-6

            def shifted(delta, k=k, idx=idx):
                xs = values[k].copy()
                xs[idx] += delta
                new = [jnp.asarray(v) for v in values]
                new[k] = jnp.asarray(xs)
                return _q_ref(jax.tree_util.tree_unflatten(treedef, new))

            fd = (shifted(h) - shifted(-h)) / (2 * h)
            if richardson:  # (4 D(h) - D(2h)) / 3: truncation error O(h^4)
                fd = (4 * fd - (shifted(2 * h) - shifted(-2 * h)) / (4 * h)) / 3
            ad = gk[(slice(None),) + idx]
            floor = floor_frac * np.abs(q0) / max(abs(x[idx]), 1e-12)
            table[name, idx] = np.abs(ad - fd) / (np.abs(fd) + floor)
    return table


@pytest.fixture(scope="module")
def fd_tables():
    return {"symmetric": _fd_table(paper_design()), "broken": _fd_table(broken_design())}




def _check_fd(table, which, q_index, label):
    assert {name for name, _ in table} == LEAF_NAMES  # every leaf was visited
    checked = {k: v[q_index] for k, v in table.items() if v is not None}
    assert len(checked) >= 30
    worst = max(float(v.max()) for v in checked.values())
    print(f"{which}, {label}: max scaled FD error {worst:.2e} over {len(checked)} entries")
    bad = {k: float(v.max()) for k, v in checked.items() if v.max() > 1e-5}
    assert not bad, bad


LEAF_NAMES = {jax.tree_util.keystr(p) for p, _ in
              jax.tree_util.tree_flatten_with_path(paper_design())[0]}


@pytest.mark.slow
@pytest.mark.parametrize("which", ["symmetric", "broken"])
def test_eigenvalue_gradients_match_finite_differences(fd_tables, which):
    """Cluster sums of omega^2 (and single eigenvalues where they are simple)."""
    _check_fd(fd_tables[which], which, EIG_Q[which], "eigenvalues")
    if which == "broken":  # the coverage variables were checked at an interior point
        t = fd_tables[which]
        assert t[".piezo.start", (0,)] is not None and t[".piezo.extent", (0,)] is not None


@pytest.mark.parametrize("which", ["symmetric",
                                   "broken"])
@pytest.mark.slow
def test_subspace_gradients_match_finite_differences(fd_tables, which):
    """Participations of a fixed load in the whole clusters (rock+vertical, torsion, horizontal)."""
    _check_fd(fd_tables[which], which, SUBSPACE_Q, "subspaces")


@pytest.mark.parametrize("which", ["symmetric",
                                   "broken"])
@pytest.mark.slow
def test_rock_pair_and_vertical_subspace_gradients(fd_tables, which):
    """The rock pair's own subspace and the vertical mode's, separately (a regression check:
    a degeneracy tolerance that is too coarse merges them and breaks exactly these)."""
    _check_fd(fd_tables[which], which, ROCK_VERTICAL_Q, "rock pair / vertical")


# ---------------------------------------------------------------- four-fold symmetry


def _rotation_operator(cmap):
    """Orthogonal P on the reduced DOF: the +90 deg rotation about z of a displacement field."""
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

    def image(node):  # 0-based paper nodes: 0 -> 0, 1 + k + 4 j -> 1 + (k + 1) % 4 + 4 j
        if node == 0:
            return 0
        j, k = divmod(node - 1, 4)
        return 1 + (k + 1) % 4 + 4 * j

    pos = {int(d): i for i, d in enumerate(cmap.free_dofs)}
    n = cmap.n_dof
    P = np.zeros((n, n))
    for dof in cmap.free_dofs:
        node, c = divmod(int(dof), 6)
        if c % 3:
            continue
        src = [pos[6 * node + c + t] for t in range(3)]
        dst = [pos[6 * image(node) + c + t] for t in range(3)]
        P[np.ix_(dst, src)] = rz
    return P


def test_rotation_by_90_degrees_maps_modes_to_themselves(paper):
    _, m = paper
    K, M, phi = np.asarray(m.K), np.asarray(m.M), np.asarray(m.phi)
    P = _rotation_operator(m.cmap)
    np.testing.assert_allclose(P @ P.T, np.eye(102), atol=1e-15)
    np.testing.assert_allclose(P.T @ K @ P, K, rtol=0, atol=1e-12 * np.abs(K).max())
    np.testing.assert_allclose(P.T @ M @ P, M, rtol=0, atol=1e-12 * np.abs(M).max())
    for a, b in CLUSTERS:
        proj = phi[:, a:b] @ phi[:, a:b].T
        np.testing.assert_allclose(P @ proj @ P.T, proj, atol=1e-6 * np.abs(proj).max())
        if b - a == 1:  # vertical and torsion: invariant modes
            assert abs(phi[:, a] @ M @ P @ phi[:, a]) == pytest.approx(1.0, abs=1e-8)
        else:  # the pairs: the rotation maps one mode of the pair onto the other
            c = phi[:, a:b].T @ M @ P @ phi[:, a:b]
            np.testing.assert_allclose(c @ c.T, np.eye(2), atol=1e-8)
            assert abs(np.trace(c)) < 1e-6  # a 90-degree rotation within the pair


def test_rotated_broken_design_has_the_same_spectrum():
    d = broken_design()
    w0 = reference_modes(d, 12)[0]
    f0 = np.asarray(modal.modes(d, 12).omega2)
    for s in (1, 2, 3):
        ds = rotate_design(d, s)
        assert not np.allclose(ds.geometry.radius, d.geometry.radius)
        w = reference_modes(ds, 12)[0]
        np.testing.assert_allclose(w[:6], w0[:6], rtol=1e-11)
        np.testing.assert_allclose(w, w0, rtol=1e-9)
        f = np.asarray(modal.modes(ds, 12).omega2)
        np.testing.assert_allclose(f[:6], f0[:6], rtol=1e-10)
        np.testing.assert_allclose(f, f0, rtol=1e-7)
    # the fold angles permuted at the symmetric design: nothing changes
    p = paper_design()
    np.testing.assert_allclose(reference_modes(rotate_design(p, 1))[0],
                               reference_modes(p)[0], rtol=1e-11)


# ------------------------------------------------------------------------- mesh refinement


@pytest.mark.slow
def test_refined_mesh_is_rayleigh_ritz_monotone():
    """n_sub = 2 contains the n_sub = 1 trial space: every frequency can only go down, a little.

    (The refinement's effect on the rock modes is 2e-8 relative, so this needs a solver
    that is accurate at the low end although w_max grows from 1.9e13 to 1.0e16.)
    """
    w1 = reference_modes(paper_design(1))[0]
    w2, _, K2, _ = reference_modes(paper_design(2))
    assert K2.shape == (102 + 6 * 20,) * 2
    assert np.all(w2 <= w1 * (1 + 1e-12)), (w1, w2)
    np.testing.assert_allclose(w2, w1, rtol=1e-4)
    # the library's solve, with its rigid-body check on (it once rejected this mesh)
    m1 = modal.modes(paper_design(1), 6)
    m2 = modal.modes(paper_design(2), 6)
    assert m2.cmap.n_dof == 222
    np.testing.assert_allclose(np.asarray(m2.omega2), w2, rtol=1e-10)
    assert np.all(np.asarray(m2.omega2) <= np.asarray(m1.omega2) * (1 + 1e-12))
    np.testing.assert_allclose(np.asarray(m2.frequencies_hz), modal.PAPER_TABLE3_EQUATION,
                               rtol=1e-3)
