"""A NumPy/SciPy reference implementation of the jaxplat model, sharing no numerical code.

Written from the model description (paper Sec. 3-5, DESIGN.md sec. 2-3 and the
docstrings of jaxplat's modules), not by calling or copying jaxplat: the 20-element
frame of laminated piezo beams with full coverage (closed-form uniform-beam
matrices), master-slave rigid links, supports and the lumped RWA, the generalised
eigenproblem by ``scipy.linalg.eigh``, modal reduction, ZOH by ``scipy.linalg.expm``,
the lifted periodic-output-feedback cost by ``scipy.linalg.solve_discrete_lyapunov``,
and the stationary covariance of the POF loop.

Parameters are a plain dict of NumPy arrays (:func:`paper_params`), the same
quantities as ``jaxplat.design.Design`` (SI units).  Only full piezo coverage
(start 0, extent 1) is supported: the laminate is uniform along each piezo beam.

Eigensolver: ``eig="inverse"`` (default) solves ``M v = mu K v`` and takes
``lam = 1 / mu``, which keeps full relative accuracy for the lowest modes
(the frame's omega^2 spans 8e4 .. 2e13); ``eig="direct"`` solves ``K v = lam M v``
as SciPy users usually would (docs/performance.md reports the difference).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

N_FOLD = 4
N_EL = 20
PIEZO = (5, 6, 7, 8, 13, 14, 15, 16)
VERTICAL = (1, 2, 3, 4, 9, 10, 11, 12, 17, 18, 19, 20)


def paper_params() -> dict:
    """The paper design (Tables 1-2) with jaxplat's calibrated geometry defaults (DESIGN.md sec. 2)."""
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


# --------------------------------------------------------------------------- geometry
def _connectivity():
    c = {}
    for k in range(N_FOLD):
        c[1 + k] = (2 + k, 6 + k)
        c[5 + k] = (6 + k, 10 + k)
        c[9 + k] = (10 + k, 14 + k)
        c[13 + k] = (14 + k, 18 + k)
        c[17 + k] = (18 + k, 22 + k)
    return c


def topology(n_sub: int = 1):
    """(n_nodes, conn (n_el, 2) 0-based, beam (n_el,) 1-based)."""
    c0 = _connectivity()
    nn = 25
    conn, beam = [], []
    for e in range(1, N_EL + 1):
        i, j = c0[e]
        chain = [i - 1] + list(range(nn, nn + n_sub - 1)) + [j - 1]
        nn += n_sub - 1
        for s in range(n_sub):
            conn.append((chain[s], chain[s + 1]))
            beam.append(e)
    return nn, np.array(conn), np.array(beam)


def coordinates(p, n_sub: int = 1):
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
        c0 = _connectivity()
        extra = [(1 - s / n_sub) * xyz[c0[e][0] - 1] + (s / n_sub) * xyz[c0[e][1] - 1]
                 for e in range(1, N_EL + 1) for s in range(1, n_sub)]
        xyz = np.concatenate([xyz, np.array(extra)])
    return xyz, fold


def _tors(b, h):
    lo, hi = np.minimum(b, h), np.maximum(b, h)
    r = lo / hi
    return hi * lo**3 * (1 / 3 - 0.21 * r * (1 - r**4 / 12))


def sections(p):
    """Per-beam (20,) EA, EIy, EIz, GJ, rhoA, rhoJ including the two PZT layers."""
    b, h = np.asarray(p["width"], float), np.asarray(p["thickness"], float)
    Ea, Ga, ra = p["al_E"], p["al_G"], p["al_rho"]
    Ep, Gp, rp = p["pz_E"], p["pz_G"], p["pz_rho"]
    Iy, Iz = b * h**3 / 12, h * b**3 / 12
    EA, EIy, EIz, GJ = Ea * b * h, Ea * Iy, Ea * Iz, Ga * _tors(b, h)
    rA, rJ = ra * b * h, ra * (Iy + Iz)
    for i, e in enumerate(PIEZO):
        j = e - 1
        hp = p["pz_thickness"][i]
        bb, hb = b[j], h[j]
        ht = hb + 2 * hp
        ap = 2 * bb * hp
        Iyp = (2 / 3) * bb * ((hb / 2 + hp) ** 3 - (hb / 2) ** 3)
        Izp = 2 * hp * bb**3 / 12
        geff = (Ga * hb**3 + Gp * (ht**3 - hb**3)) / ht**3
        EA[j] += Ep * ap
        EIy[j] += Ep * Iyp
        EIz[j] += Ep * Izp
        GJ[j] = geff * _tors(bb, ht)
        rA[j] += rp * ap
        rJ[j] += rp * (Iyp + Izp)
    return EA, EIy, EIz, GJ, rA, rJ


def _frames(xyz, conn, beam, fold):
    d = xyz[conn[:, 1]] - xyz[conn[:, 0]]
    L = np.linalg.norm(d, axis=1)
    ex = d / L[:, None]
    vert = np.isin(beam, VERTICAL)
    vxz = np.where(vert[:, None], fold[(beam - 1) % 4], np.array([0.0, 0.0, 1.0]))
    zt = vxz - np.sum(vxz * ex, 1)[:, None] * ex
    ez = zt / np.linalg.norm(zt, axis=1)[:, None]
    ey = np.cross(ez, ex)
    R = np.stack([ex, ey, ez], 1)  # rows: local axes
    T = np.zeros((len(L), 12, 12))
    for b in range(4):
        T[:, 3 * b:3 * b + 3, 3 * b:3 * b + 3] = R
    return L, T


def element_matrices(L, EA, EIy, EIz, GJ, rA, rJ):
    """Local 12 x 12 stiffness and consistent mass of uniform Euler-Bernoulli elements (vectorised)."""
    n = L.size
    K = np.zeros((n, 12, 12))
    M = np.zeros((n, 12, 12))
    bar = np.array([[1.0, -1.0], [-1.0, 1.0]])
    cm = np.array([[2.0, 1.0], [1.0, 2.0]]) / 6
    ax, tx = [0, 6], [3, 9]
    K[np.ix_(range(n), ax, ax)] = (EA / L)[:, None, None] * bar
    K[np.ix_(range(n), tx, tx)] = (GJ / L)[:, None, None] * bar
    M[np.ix_(range(n), ax, ax)] = (rA * L)[:, None, None] * cm
    M[np.ix_(range(n), tx, tx)] = (rJ * L)[:, None, None] * cm
    l_ = L[:, None, None]
    kb = np.stack([np.stack([12 + 0 * L, 6 * L, -12 + 0 * L, 6 * L], 1),
                   np.stack([6 * L, 4 * L**2, -6 * L, 2 * L**2], 1),
                   np.stack([-12 + 0 * L, -6 * L, 12 + 0 * L, -6 * L], 1),
                   np.stack([6 * L, 2 * L**2, -6 * L, 4 * L**2], 1)], 1) / l_**3
    mb = np.stack([np.stack([156 + 0 * L, 22 * L, 54 + 0 * L, -13 * L], 1),
                   np.stack([22 * L, 4 * L**2, 13 * L, -3 * L**2], 1),
                   np.stack([54 + 0 * L, 13 * L, 156 + 0 * L, -22 * L], 1),
                   np.stack([-13 * L, -3 * L**2, -22 * L, 4 * L**2], 1)], 1) * l_ / 420
    v = [1, 5, 7, 11]  # v, theta_z (v' = theta_z)
    w = [2, 4, 8, 10]  # w, theta_y (w' = -theta_y)
    sg = np.array([1.0, -1.0, 1.0, -1.0])
    ss = sg[:, None] * sg[None, :]
    K[np.ix_(range(n), v, v)] = EIz[:, None, None] * kb
    K[np.ix_(range(n), w, w)] = EIy[:, None, None] * kb * ss
    M[np.ix_(range(n), v, v)] = rA[:, None, None] * mb
    M[np.ix_(range(n), w, w)] = rA[:, None, None] * mb * ss
    return K, M


def assemble(p, n_sub: int = 1):
    """Unconstrained K, M (6 n_nodes), the element data and the piezo load/charge vectors."""
    nn, conn, beam = topology(n_sub)
    xyz, fold = coordinates(p, n_sub)
    L, T = _frames(xyz, conn, beam, fold)
    props = [a[beam - 1] for a in sections(p)]
    kl, ml = element_matrices(L, *props)
    kg = np.einsum("eji,ejk,ekl->eil", T, kl, T)
    mg = np.einsum("eji,ejk,ekl->eil", T, ml, T)
    dofs = (6 * conn[:, :, None] + np.arange(6)).reshape(-1, 12)
    n = 6 * nn
    K = np.zeros((n, n))
    M = np.zeros((n, n))
    for e in range(len(L)):
        ix = np.ix_(dofs[e], dofs[e])
        K[ix] += kg[e]
        M[ix] += mg[e]
    # piezo: actuator N_p (du - z_p dw), sensor -b e31 (du + z_p dw) per fully covered element
    act = np.zeros((n, 8))
    sen = np.zeros((n, 8))
    du = np.zeros(12)
    du[[0, 6]] = [-1.0, 1.0]
    dw = np.zeros(12)
    dw[[4, 10]] = [1.0, -1.0]  # w'(L) - w'(0) = theta_y1 - theta_y2
    e31 = p["pz_d31"] * p["pz_E"]
    for e in range(len(L)):
        bm = int(beam[e])
        if bm not in PIEZO:
            continue
        i = PIEZO.index(bm)
        bw, hb, hp = p["width"][bm - 1], p["thickness"][bm - 1], p["pz_thickness"][i]
        zp = hb / 2 + hp / 2
        a_loc = bw * p["pz_E"] * p["pz_d31"] * (du - zp * dw)
        s_loc = -bw * e31 * (du + zp * dw)
        act[dofs[e], i] += T[e].T @ a_loc
        sen[dofs[e], i] += T[e].T @ s_loc
    return K, M, act, sen, xyz, nn


def constrain(p, K, M, xyz, nn):
    """Master-slave links (2-5 -> 1), clamps (22-25) and the lumped RWA: (Kc, Mc, Tc)."""
    removed = {1, 2, 3, 4, 21, 22, 23, 24}
    free = np.array([6 * q + d for q in range(nn) if q not in removed for d in range(6)])
    Tc = np.zeros((6 * nn, free.size))
    Tc[free, np.arange(free.size)] = 1.0
    for s in (1, 2, 3, 4):
        r = xyz[s] - xyz[0]
        sk = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        blk = np.eye(6)
        blk[:3, 3:] = -sk
        Tc[6 * s:6 * s + 6, 0:6] = blk  # node 1 is the first free node: reduced DOF 0..5
    Kc = Tc.T @ K @ Tc
    Mc = Tc.T @ M @ Tc
    Mc[np.arange(6), np.arange(6)] += np.concatenate([np.full(3, p["rwa_mass"]), p["rwa_inertia"]])
    return 0.5 * (Kc + Kc.T), 0.5 * (Mc + Mc.T), Tc


def modes(Kc, Mc, k: int = 6, eig: str = "inverse"):
    """Lowest k eigenpairs, mass-normalised."""
    if eig == "inverse":
        mu, v = sla.eigh(Mc, Kc, subset_by_index=[Kc.shape[0] - k, Kc.shape[0] - 1])
        mu, v = mu[::-1], v[:, ::-1]
        return 1.0 / mu, v / np.sqrt(mu)
    if eig == "direct":
        lam, v = sla.eigh(Kc, Mc, subset_by_index=[0, k - 1])
        return lam, v
    raise ValueError(eig)


def reduced_plant(p, n_modes: int = 6, n_sub: int = 1, eig: str = "inverse"):
    """``(A, B, C, E, omega)`` of the modal plant (Eq. 39-47) and the RWA displacement map."""
    K, M, act, sen, xyz, nn = assemble(p, n_sub)
    Kc, Mc, Tc = constrain(p, K, M, xyz, nn)
    lam, phi = modes(Kc, Mc, n_modes, eig)
    om = np.sqrt(lam)
    zeta = 0.5 * (p["damp_k"] * om + p["damp_m"] / om)
    h = Tc.T @ act
    Pm = p["gc"] * (Tc.T @ sen)
    r = n_modes
    A = np.block([[np.zeros((r, r)), np.eye(r)], [-np.diag(om**2), -np.diag(2 * zeta * om)]])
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


def pof_cost(plant, K, tau, Q, R, W):
    """Lifted POF cost ``J = trace(X X0)``, ``A_cl^T X A_cl - X + W_period = 0``.

    ``X0 = Gamma_w_lift (I_N (x) W / Delta) Gamma_w_lift^T`` (white noise of intensity W
    held per fast step, injected over one period).
    """
    N = K.shape[0]
    Phi, G, Gw = sample(plant["A"], plant["B"], plant["E"], tau, N)
    C = plant["C"]
    n = Phi.shape[0]
    Mm = np.eye(n)
    Wp = np.zeros((n, n))
    for kl in K:
        kc = kl @ C
        Wp += Mm.T @ Q @ Mm + kc.T @ R @ kc
        Mm = Phi @ Mm + G @ kc
    Wp = 0.5 * (Wp + Wp.T)
    blocks = [np.linalg.matrix_power(Phi, N - 1 - l) @ Gw for l in range(N)]
    gwl = np.hstack(blocks)
    delta = tau / N
    X0 = gwl @ np.kron(np.eye(N), W / delta) @ gwl.T
    X = sla.solve_discrete_lyapunov(Mm.T, Wp)
    return float(np.sum(X * X0.T))


def covariance(plant, K, tau, W, Cz=None):
    """Stationary sensor (and Cz) RMS over the fast instants of the POF loop; ``(rms_y, rms_z, rho)``."""
    N = K.shape[0]
    Phi, G, Gw = sample(plant["A"], plant["B"], plant["E"], tau, N)
    C = plant["C"]
    n = Phi.shape[0]
    delta = tau / N
    qd = Gw @ (W / delta) @ Gw.T
    Ms, Ss = [np.eye(n)], [np.zeros((n, n))]
    for kl in K:
        Ms.append(Phi @ Ms[-1] + G @ kl @ C)
        Ss.append(Phi @ Ss[-1] @ Phi.T + qd)
    acl = Ms[-1]
    rho = float(np.max(np.abs(np.linalg.eigvals(acl))))
    if rho >= 1:
        return np.full(C.shape[0], np.inf), None, rho
    X0 = sla.solve_discrete_lyapunov(acl, 0.5 * (Ss[-1] + Ss[-1].T))
    Pl = [Ms[l] @ X0 @ Ms[l].T + Ss[l] for l in range(N)]
    vy = np.mean([np.diag(C @ P @ C.T) for P in Pl], axis=0)
    vz = None if Cz is None else np.mean([np.diag(Cz @ P @ Cz.T) for P in Pl], axis=0)
    return np.sqrt(vy), (None if vz is None else np.sqrt(vz)), rho


def forward_cost(p, K, tau, Q=1e12, R=0.5, W=5e-4, n_modes=6, n_sub=1, eig="inverse"):
    """Design parameters + gains -> POF cost (the benchmark's forward)."""
    pl = reduced_plant(p, n_modes, n_sub, eig)
    n, m = pl["A"].shape[0], pl["B"].shape[1]
    return pof_cost(pl, np.asarray(K), tau, Q * np.eye(n), R * np.eye(m), W * np.eye(3))


def montecarlo_sample(p, K, tau, W=5e-4, n_modes=6):
    """One Monte Carlo sample: attenuation per sensor (dB) and closed-loop spectral radius."""
    pl = reduced_plant(p, n_modes)
    K = np.asarray(K)
    yo, _, _ = covariance(pl, np.zeros_like(K), tau, W * np.eye(3))
    yc, _, rho = covariance(pl, K, tau, W * np.eye(3))
    return 20 * np.log10(yo / yc), rho
