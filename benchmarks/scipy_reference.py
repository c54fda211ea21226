"""A NumPy/SciPy reference implementation of the jaxplat model, sharing no numerical code.

Written from the model description (paper Sec. 3-5 and the docstrings of jaxplat's
modules), not by calling or copying jaxplat: the 20-element frame of laminated piezo
beams with full coverage (closed-form uniform Euler-Bernoulli matrices), master-slave
rigid links, supports and the lumped RWA, the generalised eigenproblem by
``scipy.linalg.eigh``, modal reduction, ZOH by ``scipy.linalg.expm``, the lifted
periodic-output-feedback cost by ``scipy.linalg.solve_discrete_lyapunov``, and the
stationary covariance of the POF loop.

It is written as a competent SciPy user would write it for speed, so that the
benchmark (``benchmarks/run.py``) compares against a fair baseline:

* everything that depends only on the mesh (connectivity, DOF maps, the flat
  ``row * n + col`` scatter indices, piezo-element maps, free/slave DOFs) is computed
  once per ``n_sub`` and cached (:func:`topology`);
* element matrices, frames and piezo load/charge vectors are vectorised over the
  elements; global assembly is one :func:`numpy.bincount` per matrix;
* the rigid links are applied by index operations (``T^T K T`` without forming the
  dense transformation);
* the lifted cost and the covariances use recurrences (no matrix powers), and one
  Monte Carlo sample builds the plant, the ZOH and the noise recursion once and
  shares them between the open and the closed loop.

Parameters are a plain dict of NumPy arrays (:func:`paper_params`), the same
quantities as ``jaxplat.design.Design`` (SI units).  Only full piezo coverage
(start 0, extent 1) is supported: the laminate is uniform along each piezo beam.

Eigensolver: ``eig="inverse"`` (default) solves ``M v = mu K v`` and takes
``lam = 1 / mu``, which keeps full relative accuracy for the lowest modes
(the frame's omega^2 spans 8e4 .. 2e13); ``eig="direct"`` solves ``K v = lam M v``
as SciPy users usually would (docs/performance.md reports the difference).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg as sla

N_FOLD = 4
N_EL = 20
PIEZO = (5, 6, 7, 8, 13, 14, 15, 16)
VERTICAL = (1, 2, 3, 4, 9, 10, 11, 12, 17, 18, 19, 20)
SLAVES = (1, 2, 3, 4)  # nodes 2-5 (0-based 1-4), rigidly linked to node 1 (the RWA centroid)
CLAMPED = (21, 22, 23, 24)  # nodes 22-25


def paper_params() -> dict:
    """The paper design (Tables 1-2) with jaxplat's calibrated geometry defaults."""
    ep = 109.9e9
    return dict(
        al_E=73.1e9, al_G=30e9, al_rho=2790.0,
        pz_E=ep, pz_G=ep / (2 * 1.31), pz_rho=7800.0, pz_d31=320e-12,
        radius=np.full(4, 0.05114687273), rwa_height=0.01975454253,
        fold_angle=np.full(4, 1.802711527),
        vertical_lengths=np.tile([0.01380950202, 0.005, 0.01380950202], (4, 1)),
        horizontal_lengths=np.full((4, 2), 0.055),
        width=np.full(20, 0.020), thickness=np.full(20, 0.005),
        pz_thickness=np.full(8, 0.001), gc=1e4,
        rwa_mass=10.0, rwa_inertia=np.array([0.04, 0.04, 0.08]),
        damp_k=2e-4, damp_m=0.0,
    )
def params_from_design(design) -> dict:
    """The parameter dict of a ``jaxplat.design.Design`` (reads its leaves; full coverage only)."""
    a = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    pz = design.piezo
    if not (np.allclose(a(pz.start), 0.0) and np.allclose(a(pz.extent), 1.0)):
        raise ValueError("scipy_reference supports full piezo coverage only (start 0, extent 1)")
    if tuple(pz.beams) != PIEZO:
        raise ValueError(f"scipy_reference supports the paper's piezo beams {PIEZO} only")
    g = design.geometry
    return dict(
        al_E=float(a(design.aluminium.E)), al_G=float(a(design.aluminium.G)), al_rho=float(a(design.aluminium.rho)),
        pz_E=float(a(design.pzt.E)), pz_G=float(a(design.pzt.G)), pz_rho=float(a(design.pzt.rho)),
        pz_d31=float(a(design.pzt.d31)), radius=a(g.radius), rwa_height=float(a(g.rwa_height)),
        fold_angle=a(g.fold_angle), vertical_lengths=a(g.vertical_lengths),
        horizontal_lengths=a(g.horizontal_lengths), width=a(design.sections.width),
        thickness=a(design.sections.thickness), pz_thickness=a(pz.thickness), gc=float(a(pz.gc)),
        rwa_mass=float(a(design.rwa.mass)), rwa_inertia=a(design.rwa.inertia),
        damp_k=float(a(design.damping.stiffness_coef)), damp_m=float(a(design.damping.mass_coef)),
    )


# --------------------------------------------------------------------------- mesh (cached)
def _connectivity():
    c = {}
    for k in range(N_FOLD):
        c[1 + k] = (2 + k, 6 + k)
        c[5 + k] = (6 + k, 10 + k)
        c[9 + k] = (10 + k, 14 + k)
        c[13 + k] = (14 + k, 18 + k)
        c[17 + k] = (18 + k, 22 + k)
    return c


class Topology:
    """Everything that depends on the mesh only (built once per ``n_sub``, :func:`topology`)."""

    def __init__(self, n_sub: int):
        c0 = _connectivity()
        nn = 25
        conn, beam, ends, frac = [], [], [], []
        for e in range(1, N_EL + 1):
            i, j = c0[e]
            chain = [i - 1] + list(range(nn, nn + n_sub - 1)) + [j - 1]
            nn += n_sub - 1
            for s in range(n_sub):
                conn.append((chain[s], chain[s + 1]))
                beam.append(e)
            for s in range(1, n_sub):
                ends.append((i - 1, j - 1))
                frac.append(s / n_sub)
        self.n_sub, self.nn, self.n = n_sub, nn, 6 * nn
        self.conn, self.beam = np.array(conn), np.array(beam)
        self.sub_ends = np.array(ends, dtype=int).reshape(-1, 2)  # interior nodes: end nodes of the beam
        self.sub_frac = np.array(frac)
        self.dofs = (6 * self.conn[:, :, None] + np.arange(6)).reshape(-1, 12)
        self.flat = (self.dofs[:, :, None] * self.n + self.dofs[:, None, :]).ravel()  # bincount scatter
        self.vertical = np.isin(self.beam, VERTICAL)
        self.fold_of = (self.beam - 1) % 4
        pe = np.nonzero(np.isin(self.beam, PIEZO))[0]
        self.piezo_el = pe
        self.piezo_idx = np.array([PIEZO.index(int(b)) for b in self.beam[pe]], dtype=int)
        self.piezo_flat = (self.dofs[pe] * 8 + self.piezo_idx[:, None]).ravel()
        removed = set(SLAVES) | set(CLAMPED)
        self.free = np.array([6 * q + d for q in range(nn) if q not in removed for d in range(6)])
        self.slave_dofs = (6 * np.array(SLAVES)[:, None] + np.arange(6)).reshape(-1)  # (24,)
        self.nf = self.free.size


@functools.lru_cache(maxsize=16)
def topology(n_sub: int = 1) -> Topology:
    """The cached :class:`Topology` of the mesh with ``n_sub`` elements per beam."""
    return Topology(int(n_sub))


def coordinates(p, n_sub: int = 1):
    """Node coordinates (nn, 3) and the fold directions (4, 3)."""
    tp = topology(n_sub)
    th = np.arange(4) * np.pi / 2
    radial = np.stack([np.cos(th), np.sin(th), np.zeros(4)], 1)
    ang = th + np.asarray(p["fold_angle"])
    fold = np.stack([np.cos(ang), np.sin(ang), np.zeros(4)], 1)
    ez = np.array([0.0, 0.0, 1.0])
    lv, lh = np.asarray(p["vertical_lengths"]), np.asarray(p["horizontal_lengths"])
    hgt = lv.sum(1)
    top = np.asarray(p["radius"])[:, None] * radial + hgt[:, None] * ez
    n6 = top - lv[:, :1] * ez
    n10 = n6 + lh[:, :1] * fold
    n14 = n10 - lv[:, 1:2] * ez
    n18 = n14 - lh[:, 1:2] * fold
    n22 = n18 - lv[:, 2:3] * ez
    n1 = (hgt.mean() + p["rwa_height"]) * ez
    xyz = np.concatenate([n1[None], top, n6, n10, n14, n18, n22])
    if n_sub > 1:
        f = tp.sub_frac[:, None]
        xyz = np.concatenate([xyz, (1 - f) * xyz[tp.sub_ends[:, 0]] + f * xyz[tp.sub_ends[:, 1]]])
    return xyz, fold


def _tors(b, h):
    lo, hi = np.minimum(b, h), np.maximum(b, h)
    r = lo / hi
    return hi * lo**3 * (1 / 3 - 0.21 * r * (1 - r**4 / 12))


_PZ = np.array(PIEZO) - 1


def sections(p):
    """Per-beam (20,) EA, EIy, EIz, GJ, rhoA, rhoJ including the two PZT layers."""
    b, h = np.asarray(p["width"], float), np.asarray(p["thickness"], float)
    Ea, Ga, ra = p["al_E"], p["al_G"], p["al_rho"]
    Ep, Gp, rp = p["pz_E"], p["pz_G"], p["pz_rho"]
    Iy, Iz = b * h**3 / 12, h * b**3 / 12
    EA, EIy, EIz, GJ = Ea * b * h, Ea * Iy, Ea * Iz, Ga * _tors(b, h)
    rA, rJ = ra * b * h, ra * (Iy + Iz)
    hp = np.asarray(p["pz_thickness"], float)
    bb, hb = b[_PZ], h[_PZ]
    ht = hb + 2 * hp
    ap = 2 * bb * hp
    Iyp = (2 / 3) * bb * ((hb / 2 + hp) ** 3 - (hb / 2) ** 3)
    Izp = 2 * hp * bb**3 / 12
    geff = (Ga * hb**3 + Gp * (ht**3 - hb**3)) / ht**3
    EA[_PZ] += Ep * ap
    EIy[_PZ] += Ep * Iyp
    EIz[_PZ] += Ep * Izp
    GJ[_PZ] = geff * _tors(bb, ht)
    rA[_PZ] += rp * ap
    rJ[_PZ] += rp * (Iyp + Izp)
    return EA, EIy, EIz, GJ, rA, rJ


def _frames(xyz, tp: Topology, fold):
    d = xyz[tp.conn[:, 1]] - xyz[tp.conn[:, 0]]
    L = np.linalg.norm(d, axis=1)
    ex = d / L[:, None]
    vxz = np.where(tp.vertical[:, None], fold[tp.fold_of], np.array([0.0, 0.0, 1.0]))
    zt = vxz - np.sum(vxz * ex, 1)[:, None] * ex
    ez = zt / np.linalg.norm(zt, axis=1)[:, None]
    ey = np.cross(ez, ex)
    R = np.stack([ex, ey, ez], 1)  # rows: local axes
    T = np.zeros((len(L), 12, 12))
    for b in range(4):
        T[:, 3 * b:3 * b + 3, 3 * b:3 * b + 3] = R
    return L, T


_AX, _TX = np.ix_([0, 6], [0, 6]), np.ix_([3, 9], [3, 9])
_V = np.ix_([1, 5, 7, 11], [1, 5, 7, 11])  # v, theta_z (v' = theta_z)
_W = np.ix_([2, 4, 8, 10], [2, 4, 8, 10])  # w, theta_y (w' = -theta_y)
_SS = np.outer([1.0, -1.0, 1.0, -1.0], [1.0, -1.0, 1.0, -1.0])
_BAR = np.array([[1.0, -1.0], [-1.0, 1.0]])
_CM = np.array([[2.0, 1.0], [1.0, 2.0]]) / 6
# bending blocks as polynomials in L: kb = (K0 + K1 L + K2 L^2) / L^3, mb = (M0 + M1 L + M2 L^2) L / 420
_K0 = np.array([[12, 0, -12, 0], [0, 0, 0, 0], [-12, 0, 12, 0], [0, 0, 0, 0]], float)
_K1 = np.array([[0, 6, 0, 6], [6, 0, -6, 0], [0, -6, 0, -6], [6, 0, -6, 0]], float)
_K2 = np.array([[0, 0, 0, 0], [0, 4, 0, 2], [0, 0, 0, 0], [0, 2, 0, 4]], float)
_M0 = np.array([[156, 0, 54, 0], [0, 0, 0, 0], [54, 0, 156, 0], [0, 0, 0, 0]], float)
_M1 = np.array([[0, 22, 0, -13], [22, 0, 13, 0], [0, 13, 0, -22], [-13, 0, -22, 0]], float)
_M2 = np.array([[0, 0, 0, 0], [0, 4, 0, -3], [0, 0, 0, 0], [0, -3, 0, 4]], float)


def element_matrices(L, EA, EIy, EIz, GJ, rA, rJ):
    """Local 12 x 12 stiffness and consistent mass of uniform Euler-Bernoulli elements (vectorised)."""
    n = L.size
    K = np.zeros((n, 12, 12))
    M = np.zeros((n, 12, 12))
    K[(slice(None),) + _AX] = (EA / L)[:, None, None] * _BAR
    K[(slice(None),) + _TX] = (GJ / L)[:, None, None] * _BAR
    M[(slice(None),) + _AX] = (rA * L)[:, None, None] * _CM
    M[(slice(None),) + _TX] = (rJ * L)[:, None, None] * _CM
    l_ = L[:, None, None]
    kb = (_K0 + _K1 * l_ + _K2 * l_**2) / l_**3
    mb = (_M0 + _M1 * l_ + _M2 * l_**2) * (l_ / 420)
    K[(slice(None),) + _V] = EIz[:, None, None] * kb
    K[(slice(None),) + _W] = EIy[:, None, None] * kb * _SS
    M[(slice(None),) + _V] = rA[:, None, None] * mb
    M[(slice(None),) + _W] = rA[:, None, None] * mb * _SS
    return K, M


_DU = np.zeros(12)
_DU[[0, 6]] = [-1.0, 1.0]
_DW = np.zeros(12)
_DW[[4, 10]] = [1.0, -1.0]  # w'(L) - w'(0) = theta_y1 - theta_y2


def assemble(p, n_sub: int = 1):
    """Unconstrained K, M (6 nn, 6 nn), piezo actuator/sensor vectors (6 nn, 8), xyz, nn."""
    tp = topology(n_sub)
    xyz, fold = coordinates(p, n_sub)
    L, T = _frames(xyz, tp, fold)
    props = [a[tp.beam - 1] for a in sections(p)]
    kl, ml = element_matrices(L, *props)
    Tt = T.transpose(0, 2, 1)
    kg = Tt @ kl @ T
    mg = Tt @ ml @ T
    n = tp.n
    K = np.bincount(tp.flat, kg.ravel(), minlength=n * n).reshape(n, n)
    M = np.bincount(tp.flat, mg.ravel(), minlength=n * n).reshape(n, n)
    # piezo: actuator N_p (du - z_p dw), sensor -b e31 (du + z_p dw) per fully covered element
    pe, pi = tp.piezo_el, tp.piezo_idx
    bm = tp.beam[pe] - 1
    bw, hb = np.asarray(p["width"])[bm], np.asarray(p["thickness"])[bm]
    hp = np.asarray(p["pz_thickness"])[pi]
    zp = (hb / 2 + hp / 2)[:, None]
    e31 = p["pz_d31"] * p["pz_E"]
    a_loc = (bw * e31)[:, None] * (_DU - zp * _DW)
    s_loc = (-bw * e31)[:, None] * (_DU + zp * _DW)
    Tpe = Tt[pe]
    act = np.bincount(tp.piezo_flat, np.einsum("eij,ej->ei", Tpe, a_loc).ravel(), minlength=n * 8).reshape(n, 8)
    sen = np.bincount(tp.piezo_flat, np.einsum("eij,ej->ei", Tpe, s_loc).ravel(), minlength=n * 8).reshape(n, 8)
    return K, M, act, sen, xyz, tp.nn


class Links:
    """The master-slave map ``u = T u_c`` (nodes 2-5 rigidly on node 1, 22-25 clamped), by index.

    ``T`` keeps the free DOFs (node 1 first: constrained DOF 0..5 are the RWA's) and
    adds ``u_s = B_s u_1`` for each slave, ``B_s = [[I, -skew(r_s)], [0, I]]``.
    """

    def __init__(self, xyz, tp: Topology):
        r = xyz[list(SLAVES)] - xyz[0]  # (4, 3)
        blk = np.tile(np.eye(6), (4, 1, 1))
        z = np.zeros(4)
        blk[:, :3, 3:] = -np.stack([np.stack([z, -r[:, 2], r[:, 1]], 1), np.stack([r[:, 2], z, -r[:, 0]], 1),
                                    np.stack([-r[:, 1], r[:, 0], z], 1)], 1)
        self.blk = blk.reshape(24, 6)  # rows: slave DOFs, columns: master DOFs
        self.tp = tp

    def tt(self, X):
        """``T^T X`` for X (6 nn, k)."""
        out = X[self.tp.free].copy()
        out[:6] += self.blk.T @ X[self.tp.slave_dofs]
        return out

    def ttkt(self, K):
        """``T^T K T``."""
        tp = self.tp
        KT = K[:, tp.free]
        KT[:, :6] += K[:, tp.slave_dofs] @ self.blk
        return self.tt(KT)

    def dense(self):
        """The dense T (6 nn, nf), for checks."""
        tp = self.tp
        T = np.zeros((tp.n, tp.nf))
        T[tp.free, np.arange(tp.nf)] = 1.0
        T[tp.slave_dofs, :6] = self.blk
        return T


def constrain(p, K, M, xyz, nn):
    """Master-slave links (2-5 -> 1), clamps (22-25) and the lumped RWA: ``(Kc, Mc, links)``."""
    tp = topology((nn - 25) // (N_EL) + 1)
    links = Links(xyz, tp)
    Kc = links.ttkt(K)
    Mc = links.ttkt(M)
    Mc[np.arange(6), np.arange(6)] += np.concatenate([np.full(3, p["rwa_mass"]), p["rwa_inertia"]])
    return 0.5 * (Kc + Kc.T), 0.5 * (Mc + Mc.T), links


def modes(Kc, Mc, k: int = 6, eig: str = "inverse"):
    """Lowest k eigenpairs, mass-normalised."""
    if eig == "inverse":
        mu, v = sla.eigh(Mc, Kc, subset_by_index=[Kc.shape[0] - k, Kc.shape[0] - 1], check_finite=False)
        mu, v = mu[::-1], v[:, ::-1]
        return 1.0 / mu, v / np.sqrt(mu)
    if eig == "direct":
        lam, v = sla.eigh(Kc, Mc, subset_by_index=[0, k - 1], check_finite=False)
        return lam, v
    raise ValueError(f"eig must be 'inverse' or 'direct', got {eig!r}")


def reduced_plant(p, n_modes: int = 6, n_sub: int = 1, eig: str = "inverse"):
    """``(A, B, C, E, omega, Cz)`` of the modal plant (Eq. 39-47); Cz: RWA centroid translation."""
    K, M, act, sen, xyz, nn = assemble(p, n_sub)
    Kc, Mc, links = constrain(p, K, M, xyz, nn)
    lam, phi = modes(Kc, Mc, n_modes, eig)
    om = np.sqrt(lam)
    zeta = 0.5 * (p["damp_k"] * om + p["damp_m"] / om)
    h = links.tt(act)
    Pm = p["gc"] * links.tt(sen)
    r = n_modes
    A = np.zeros((2 * r, 2 * r))
    A[:r, r:] = np.eye(r)
    A[r:, :r] = -np.diag(om**2)
    A[r:, r:] = -np.diag(2 * zeta * om)
    B = np.vstack([np.zeros((r, 8)), phi.T @ h])
    C = np.hstack([np.zeros((8, r)), Pm.T @ phi])
    E = np.vstack([np.zeros((r, 3)), phi[0:3, :].T])
    Cz = np.hstack([phi[0:3, :], np.zeros((3, r))])
    return dict(A=A, B=B, C=C, E=E, omega=om, Cz=Cz, lam=lam)


# --------------------------------------------------------------------------- sampled data and POF
def sample(A, B, E, tau, N):
    """Delta-system (Phi, Gamma, Gamma_w) by one block expm, Delta = tau / N."""
    n, m, q = A.shape[0], B.shape[1], E.shape[1]
    blk = np.zeros((n + m + q, n + m + q))
    blk[:n, :n], blk[:n, n:n + m], blk[:n, n + m:] = A, B, E
    ex = sla.expm(blk * (tau / N))
    return ex[:n, :n], ex[:n, n:n + m], ex[:n, n + m:]


def _lift(Phi, G, C, K):
    """``M_l`` for l = 0..N, (N+1, n, n): ``M_0 = I``, ``M_{l+1} = Phi M_l + G K_l C``."""
    n = Phi.shape[0]
    Ms = np.empty((K.shape[0] + 1, n, n))
    Ms[0] = np.eye(n)
    GKC = G @ K @ C  # (N, n, n)
    for i in range(K.shape[0]):
        Ms[i + 1] = Phi @ Ms[i] + GKC[i]
    return Ms


def _noise(Phi, Gw, W, delta, N):
    """``S_l`` for l = 0..N: ``S_0 = 0``, ``S_{l+1} = Phi S_l Phi^T + Gw (W / delta) Gw^T``."""
    n = Phi.shape[0]
    qd = Gw @ (W / delta) @ Gw.T
    qd = 0.5 * (qd + qd.T)
    Ss = np.empty((N + 1, n, n))
    Ss[0] = 0.0
    for i in range(N):
        Ss[i + 1] = Phi @ Ss[i] @ Phi.T + qd
    return Ss


def pof_cost(plant, K, tau, Q, R, W):
    """Lifted POF cost ``J = trace(X X0)``, ``A_cl^T X A_cl - X + W_period = 0``.

    ``X0 = sum_l Phi^{N-1-l} Gamma_w (W / Delta) Gamma_w^T Phi^{N-1-l, T}`` (white noise of
    intensity W held per fast step, injected over one period; by the recursion ``S_N``).
    """
    N = K.shape[0]
    Phi, G, Gw = sample(plant["A"], plant["B"], plant["E"], tau, N)
    C = plant["C"]
    Ms = _lift(Phi, G, C, K)
    kc = K @ C  # (N, m, n)
    Wp = np.einsum("lji,jk,lkm->im", Ms[:-1], Q, Ms[:-1]) + np.einsum("lji,jk,lkm->im", kc, R, kc)
    Wp = 0.5 * (Wp + Wp.T)
    X0 = _noise(Phi, Gw, W, tau / N, N)[-1]
    X = sla.solve_discrete_lyapunov(Ms[-1].T, Wp)
    return float(np.sum(X * X0.T))


def _loop_stats(Ms, Ss, C, K, Cz):
    """Stationary statistics of one POF loop given its lift maps and noise recursion."""
    acl = Ms[-1]
    rho = float(np.max(np.abs(np.linalg.eigvals(acl))))
    if rho >= 1:
        inf = np.full(C.shape[0], np.inf)
        return dict(rho=rho, rms_y=inf, rms_z=np.full(Cz.shape[0], np.inf), peak_u=np.full(K.shape[1], np.inf))
    X0 = sla.solve_discrete_lyapunov(acl, 0.5 * (Ss[-1] + Ss[-1].T))
    X0 = 0.5 * (X0 + X0.T)
    Pl = Ms[:-1] @ X0 @ Ms[:-1].transpose(0, 2, 1) + Ss[:-1]  # (N, n, n)
    CzC = np.vstack([C, Cz])
    v = np.einsum("pi,lij,pj->lp", CzC, Pl, CzC).mean(0)
    kc = K @ C
    vu = np.einsum("lmi,ij,lmj->lm", kc, X0, kc)
    p = C.shape[0]
    return dict(rho=rho, rms_y=np.sqrt(v[:p]), rms_z=np.sqrt(v[p:]), peak_u=3.0 * np.sqrt(vu.max(0)))


def covariance(plant, K, tau, W, Cz=None):
    """Stationary sensor (and Cz) RMS over the fast instants of the POF loop; ``(rms_y, rms_z, rho)``."""
    N = K.shape[0]
    Phi, G, Gw = sample(plant["A"], plant["B"], plant["E"], tau, N)
    Cz_ = plant["Cz"] if Cz is None else Cz
    st = _loop_stats(_lift(Phi, G, plant["C"], K), _noise(Phi, Gw, W, tau / N, N), plant["C"], K, Cz_)
    return st["rms_y"], (None if Cz is None else st["rms_z"]), st["rho"]


def forward_cost(p, K, tau, Q=1e12, R=0.5, W=5e-4, n_modes=6, n_sub=1, eig="inverse"):
    """Design parameters + gains -> POF cost (the benchmark's forward)."""
    pl = reduced_plant(p, n_modes, n_sub, eig)
    n, m = pl["A"].shape[0], pl["B"].shape[1]
    return pof_cost(pl, np.asarray(K), tau, Q * np.eye(n), R * np.eye(m), W * np.eye(3))


def montecarlo_sample(p, K, tau, W=5e-4, n_modes=6, full=False):
    """One Monte Carlo sample: attenuation per sensor (dB) and closed-loop spectral radius.

    The plant, its ZOH and the noise recursion are built once and shared by the open and
    the closed loop.  ``full=True`` returns a dict with, as jaxplat's sample, also the RWA
    translation attenuation, the actuator 3-sigma peak and the frequencies.
    """
    pl = reduced_plant(p, n_modes)
    K = np.asarray(K)
    N = K.shape[0]
    Phi, G, Gw = sample(pl["A"], pl["B"], pl["E"], tau, N)
    Ss = _noise(Phi, Gw, W * np.eye(3), tau / N, N)
    C = pl["C"]
    K0 = np.zeros_like(K)
    op = _loop_stats(_lift(Phi, G, C, K0), Ss, C, K0, pl["Cz"])
    cl = _loop_stats(_lift(Phi, G, C, K), Ss, C, K, pl["Cz"])
    att = 20 * np.log10(op["rms_y"] / cl["rms_y"])
    if not full:
        return att, cl["rho"]
    return dict(attenuation_db=att, rwa_attenuation_db=20 * np.log10(op["rms_z"] / cl["rms_z"]),
                spectral_radius=cl["rho"], stable=cl["rho"] < 1, actuator_peak_v=cl["peak_u"],
                frequencies_hz=pl["omega"] / (2 * np.pi))
