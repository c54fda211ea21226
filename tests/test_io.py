"""File formats: design.json, NPZ, state space, the neutral model JSON (rebuilt by an
independent NumPy FE code), the ANSYS APDL input and the OpenSeesPy script."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg as sla
from conftest import assert_trees_allclose

from jaxplat import io
from jaxplat.design import PiezoLayout, paper_design


@pytest.fixture(scope="module")
def design():
    return paper_design(beam_theory="euler_bernoulli")  # the independent rebuilds below are Euler-Bernoulli


@pytest.fixture(scope="module")
def model(design):
    return io.model_dict(design)


def _partial(d, start=0.2, extent=0.5):
    p = d.piezo
    return d.replace(piezo=PiezoLayout(thickness=p.thickness, start=p.start * 0 + start,
                                       extent=p.extent * 0 + extent, gc=p.gc, beams=p.beams))


# =========================================================================== independent FE
# A plain NumPy space-frame code that knows nothing of jaxplat: it reads the neutral
# model JSON and builds K and M from the textbook 12-DOF Euler-Bernoulli element
# (Przemieniecki, "Theory of Matrix Structural Analysis", 1968) in local DOF order
# [u1 v1 w1 tx1 ty1 tz1 u2 v2 w2 tx2 ty2 tz2].


def _przemieniecki(L, EA, EIy, EIz, GJ, rhoA, rhoJ):
    k = np.zeros((12, 12))
    m = np.zeros((12, 12))
    for (a, b), val in {(0, 0): 1, (0, 6): -1, (6, 6): 1}.items():
        k[a, b] = k[b, a] = val * EA / L
    for (a, b), val in {(3, 3): 1, (3, 9): -1, (9, 9): 1}.items():
        k[a, b] = k[b, a] = val * GJ / L
    # bending in the x-y plane (v, tz), rigidity EIz
    z = EIz
    kv = {(1, 1): 12 * z / L**3, (1, 5): 6 * z / L**2, (1, 7): -12 * z / L**3, (1, 11): 6 * z / L**2,
          (5, 5): 4 * z / L, (5, 7): -6 * z / L**2, (5, 11): 2 * z / L,
          (7, 7): 12 * z / L**3, (7, 11): -6 * z / L**2, (11, 11): 4 * z / L}
    # bending in the x-z plane (w, ty), rigidity EIy; w' = -ty
    y = EIy
    kw = {(2, 2): 12 * y / L**3, (2, 4): -6 * y / L**2, (2, 8): -12 * y / L**3, (2, 10): -6 * y / L**2,
          (4, 4): 4 * y / L, (4, 8): 6 * y / L**2, (4, 10): 2 * y / L,
          (8, 8): 12 * y / L**3, (8, 10): 6 * y / L**2, (10, 10): 4 * y / L}
    c = rhoA * L / 420.0
    mv = {(1, 1): 156, (1, 5): 22 * L, (1, 7): 54, (1, 11): -13 * L, (5, 5): 4 * L**2, (5, 7): 13 * L,
          (5, 11): -3 * L**2, (7, 7): 156, (7, 11): -22 * L, (11, 11): 4 * L**2}
    mw = {(2, 2): 156, (2, 4): -22 * L, (2, 8): 54, (2, 10): 13 * L, (4, 4): 4 * L**2, (4, 8): -13 * L,
          (4, 10): -3 * L**2, (8, 8): 156, (8, 10): 22 * L, (10, 10): 4 * L**2}
    for dct, mat, f in ((kv, k, 1.0), (kw, k, 1.0), (mv, m, c), (mw, m, c)):
        for (a, b), val in dct.items():
            mat[a, b] = mat[b, a] = f * val
    for (a, b), val in {(0, 0): 2, (0, 6): 1, (6, 6): 2}.items():
        m[a, b] = m[b, a] = rhoA * L / 6 * val
    for (a, b), val in {(3, 3): 2, (3, 9): 1, (9, 9): 2}.items():
        m[a, b] = m[b, a] = rhoJ * L / 6 * val
    return k, m


def _patch_increment(L, a, b, dEA, dEIy, dEIz, dGJ, drhoA, drhoJ):
    """Element matrices of a section increment over [a, b] only, by exact polynomial integration."""
    P = np.polynomial.Polynomial
    x = P([0, 1 / L])  # xi = x / L
    herm = [1 - 3 * x**2 + 2 * x**3, L * (x - 2 * x**2 + x**3), 3 * x**2 - 2 * x**3, L * (-(x**2) + x**3)]
    lin = [1 - x, x]

    def integ(p):
        q = p.integ()
        return q(b) - q(a)

    k = np.zeros((12, 12))
    m = np.zeros((12, 12))
    v_dofs, w_dofs, w_sign = [1, 5, 7, 11], [2, 4, 8, 10], [1, -1, 1, -1]
    for i in range(4):
        for j in range(4):
            bb = integ(herm[i].deriv(2) * herm[j].deriv(2))
            nn = integ(herm[i] * herm[j])
            s = w_sign[i] * w_sign[j]
            k[v_dofs[i], v_dofs[j]] += dEIz * bb
            k[w_dofs[i], w_dofs[j]] += s * dEIy * bb
            m[v_dofs[i], v_dofs[j]] += drhoA * nn
            m[w_dofs[i], w_dofs[j]] += s * drhoA * nn
    for i, di in enumerate((0, 6)):
        for j, dj in enumerate((0, 6)):
            kk = integ(lin[i].deriv() * lin[j].deriv())
            mm = integ(lin[i] * lin[j])
            k[di, dj] += dEA * kk
            m[di, dj] += drhoA * mm
            k[di + 3, dj + 3] += dGJ * kk
            m[di + 3, dj + 3] += drhoJ * mm
    return k, m


def _skew(r):
    return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])


def rebuild_frequencies(model: dict, n: int = 6):
    """First n natural frequencies (Hz) of the model JSON, by an independent FE code."""
    ids = [nd["id"] for nd in model["nodes"]]
    pos = {nid: k for k, nid in enumerate(ids)}
    xyz = {nd["id"]: np.asarray(nd["xyz"], float) for nd in model["nodes"]}
    ndof = 6 * len(ids)
    K = np.zeros((ndof, ndof))
    M = np.zeros((ndof, ndof))
    for el in model["elements"]:
        i, j = el["nodes"]
        L = el["L"]
        d = xyz[j] - xyz[i]
        assert np.isclose(np.linalg.norm(d), L, rtol=1e-12)
        ex = d / L
        vz = np.asarray(el["vecxz"], float)
        ez = vz - vz @ ex * ex
        ez /= np.linalg.norm(ez)
        ey = np.cross(ez, ex)
        R = np.stack([ex, ey, ez])
        T = np.kron(np.eye(4), R)
        k, m = _przemieniecki(L, el["EA"], el["EIy"], el["EIz"], el["GJ"], el["rhoA"], el["rhoJ"])
        if el["piezo"] is not None:
            p = el["piezo"]
            dk, dm = _patch_increment(L, p["a"], p["b"], p["dEA"], p["dEIy"], p["dEIz"], p["dGJ"],
                                      p["drhoA"], p["drhoJ"])
            k, m = k + dk, m + dm
        dofs = np.r_[6 * pos[i]:6 * pos[i] + 6, 6 * pos[j]:6 * pos[j] + 6]
        K[np.ix_(dofs, dofs)] += T.T @ k @ T
        M[np.ix_(dofs, dofs)] += T.T @ m @ T
    slaves = {s: lk["master"] for lk in model["rigid_links"] for s in lk["slaves"]}
    removed = set(model["supports"]) | set(slaves)
    kept = [nid for nid in ids if nid not in removed]
    col = {nid: 6 * c for c, nid in enumerate(kept)}
    Tl = np.zeros((ndof, 6 * len(kept)))
    for nid in kept:
        Tl[6 * pos[nid]:6 * pos[nid] + 6, col[nid]:col[nid] + 6] = np.eye(6)
    for s, mst in slaves.items():
        blk = np.block([[np.eye(3), -_skew(xyz[s] - xyz[mst])], [np.zeros((3, 3)), np.eye(3)]])
        Tl[6 * pos[s]:6 * pos[s] + 6, col[mst]:col[mst] + 6] = blk
    Kr, Mr = Tl.T @ K @ Tl, Tl.T @ M @ Tl
    for lm in model["lumped_masses"]:
        c = col[lm["node"]]
        Mr[c:c + 6, c:c + 6] += np.diag([lm["m"]] * 3 + [lm["Ixx"], lm["Iyy"], lm["Izz"]])
    # Diagonal scaling (the matrices span ~1e-6 .. 1e13) and Rayleigh quotients of the
    # eigenvectors: eigenvalues accurate to ~1e-12 instead of the ~1e-8 of a plain solve.
    dsc = 1.0 / np.sqrt(np.diag(Kr))
    Ks, Ms = Kr * dsc[:, None] * dsc[None, :], Mr * dsc[:, None] * dsc[None, :]
    _, V = sla.eigh(Ks, Ms, subset_by_index=[0, n - 1])
    lam = np.einsum("ik,ij,jk->k", V, Ks, V) / np.einsum("ik,ij,jk->k", V, Ms, V)
    return Kr.shape[0], np.sqrt(lam) / (2 * np.pi)


def _accurate_jaxplat_frequencies(design, n=6):
    """jaxplat's constrained K, M solved with the same scaling + Rayleigh quotients as the rebuild."""
    from jaxplat.structure.modal import modes

    m = modes(design, check=False)
    K, M = np.asarray(m.K), np.asarray(m.M)
    dsc = 1.0 / np.sqrt(np.diag(K))
    Ks, Ms = K * dsc[:, None] * dsc[None, :], M * dsc[:, None] * dsc[None, :]
    _, V = sla.eigh(Ks, Ms, subset_by_index=[0, n - 1])
    lam = np.einsum("ik,ij,jk->k", V, Ks, V) / np.einsum("ik,ij,jk->k", V, Ms, V)
    return np.sqrt(lam) / (2 * np.pi)


def test_polynomial_patch_equals_closed_form():
    """The test's two element formulations agree (a full-length 'patch' = a uniform element)."""
    props = (0.055, 7.3e6, 15.2, 243.0, 21.0, 0.28, 1e-5)
    k0, m0 = _przemieniecki(*props)
    k1, m1 = _patch_increment(props[0], 0.0, props[0], *props[1:])
    np.testing.assert_allclose(k1, k0, rtol=1e-10, atol=1e-10 * np.abs(k0).max())
    np.testing.assert_allclose(m1, m0, rtol=1e-10, atol=1e-10 * np.abs(m0).max())


# =========================================================================== neutral JSON
def test_model_json_contents(design, model, tmp_path):
    path = io.export_json(design, tmp_path / "model.json")
    m = io.load_model_json(path)
    assert m["schema_version"] == io.SCHEMA_VERSION and m["units"] == "SI"
    assert [n["id"] for n in m["nodes"]] == list(range(1, 26))
    assert len(m["elements"]) == 20 and m["n_dof"] == 102
    assert m["supports"] == [22, 23, 24, 25]
    assert m["rigid_links"] == [{"master": 1, "slaves": [2, 3, 4, 5]}]
    lm = m["lumped_masses"][0]
    assert (lm["node"], lm["m"], lm["Ixx"], lm["Iyy"], lm["Izz"]) == (1, 10.0, 0.04, 0.04, 0.08)
    assert len(m["frequencies_hz"]) == 6
    np.testing.assert_allclose(m["frequencies_hz"], [46.01, 46.01, 76.28, 123.29, 197.9, 197.9], rtol=1e-3)
    el5 = m["elements"][4]
    assert el5["beam"] == 5 and el5["nodes"] == [6, 10] and el5["laminated"] and el5["piezo"] is None
    # summed laminate (Eq. 8-11): EA = b (E_b h_b + 2 E_p h_p)
    assert el5["EA"] == pytest.approx(0.02 * (73.1e9 * 0.005 + 2 * 109.9e9 * 0.001), rel=1e-12)
    el1 = m["elements"][0]
    assert not el1["laminated"] and el1["EA"] == pytest.approx(73.1e9 * 0.02 * 0.005, rel=1e-12)
    assert el1["EIy"] == pytest.approx(73.1e9 * 0.02 * 0.005**3 / 12, rel=1e-12)
    assert m == json.loads(json.dumps(model))  # same content as model_dict


def test_independent_fe_rebuild_of_model_json(design, tmp_path):
    """A NumPy FE code reading only the JSON reproduces jaxplat's first 6 frequencies."""
    m = io.load_model_json(io.export_json(design, tmp_path / "model.json"))
    n_dof, f = rebuild_frequencies(m)
    assert n_dof == 102
    # measured: worst 5.4e-9 (mode 3), the rounding of jaxplat's own eigen-solution ...
    np.testing.assert_allclose(f, m["frequencies_hz"], rtol=1e-8)
    # ... the rebuilt matrices themselves agree to ~1e-13 with jaxplat's K and M
    np.testing.assert_allclose(f, _accurate_jaxplat_frequencies(design), rtol=1e-11)


def test_independent_fe_rebuild_partial_coverage(design, tmp_path):
    """Partial PZT coverage: base section + patch increments over [a, b] rebuild exactly too."""
    d = _partial(design)
    m = io.load_model_json(io.export_json(d, tmp_path / "partial.json"))
    el5 = m["elements"][4]
    assert el5["piezo"] is not None and el5["laminated"]
    assert el5["piezo"]["a"] == pytest.approx(0.2 * 0.055) and el5["piezo"]["b"] == pytest.approx(0.7 * 0.055)
    assert el5["EA"] == pytest.approx(73.1e9 * 0.02 * 0.005, rel=1e-12)  # base only
    _, f = rebuild_frequencies(m)
    # measured 1.1e-8 (mode 3): rounding of jaxplat.structure.modal's unscaled eigen-solution
    np.testing.assert_allclose(f, m["frequencies_hz"], rtol=2e-8)
    np.testing.assert_allclose(f, _accurate_jaxplat_frequencies(d), rtol=1e-11)


def test_load_model_json_rejects_other_files(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"a": 1}))
    with pytest.raises(ValueError, match="not a jaxplat model file"):
        io.load_model_json(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not a valid JSON"):
        io.load_model_json(p)


# =========================================================================== APDL
def test_apdl_textual(design, model, tmp_path):
    text = io.export_apdl(design, tmp_path / "platform.inp").read_text()
    lines = [ln.split("!")[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    cmds = [c.strip() for ln in lines for c in ln.split("$")]
    for c in ("/PREP7", "ET,1,BEAM188", "ET,2,MASS21", "/SOLU", "ANTYPE,MODAL", "MODOPT,LANB,6", "SOLVE"):
        assert c in cmds, c
    # nodes
    nodes = {int(c.split(",")[1]): np.array([float(v) for v in c.split(",")[2:5]])
             for c in cmds if c.startswith("N,")}
    for nd in model["nodes"]:
        np.testing.assert_array_equal(nodes[nd["id"]], nd["xyz"])
    # materials / sections per property set
    mp = {}
    sec_id = None
    for c in cmds:
        f = c.split(",")
        if f[0] == "MP":
            mp.setdefault(int(f[2]), {})[f[1]] = float(f[3])
        elif f[0] == "SECTYPE":
            sec_id = int(f[1])
        elif f[0] == "SECDATA":
            mp[sec_id]["SECDATA"] = [float(v) for v in f[1:]]
    # elements: MAT,p $ SECNUM,p $ EN,id,i,j,k
    n_beam = 0
    for ln in lines:
        if "EN," in ln and "SECNUM" in ln:
            parts = [c.strip() for c in ln.split("$")]
            p = int(parts[0].split(",")[1])
            _, eid, i, j, k = parts[2].split(",")
            el = model["elements"][int(eid) - 1]
            assert [int(i), int(j)] == el["nodes"]
            # orientation node K = node i + vecxz * L: local z in the I-J-K plane
            np.testing.assert_allclose(nodes[int(k)], np.asarray(nodes[int(i)]) + np.asarray(el["vecxz"]) * el["L"],
                                       rtol=1e-14, atol=1e-15)
            E, G, dens = mp[p]["EX"], mp[p]["GXY"], mp[p]["DENS"]
            A, Iyy, _, Izz, _, J = mp[p]["SECDATA"]
            for got, want in ((E * A, el["EA"]), (E * Iyy, el["EIy"]), (E * Izz, el["EIz"]), (G * J, el["GJ"]),
                              (dens * A, el["rhoA"])):
                assert got == pytest.approx(want, rel=1e-12)
            n_beam += 1
    assert n_beam == 20
    # RWA mass, rigid regions, supports
    rwa = [c for c in cmds if c.startswith("R,")]
    assert len(rwa) == 1
    vals = [float(v) for v in rwa[0].split(",")[2:]]
    lm = model["lumped_masses"][0]
    assert vals == [lm["m"]] * 3 + [lm["Ixx"], lm["Iyy"], lm["Izz"]]
    assert any(re.fullmatch(r"EN,\d+,1", c) for c in cmds)  # MASS21 on node 1
    assert sorted(c for c in cmds if c.startswith("CERIG")) == [f"CERIG,1,{s},ALL" for s in (2, 3, 4, 5)]
    assert sorted(c for c in cmds if c.startswith("D,")) == [f"D,{n},ALL,0" for n in (22, 23, 24, 25)]


def test_apdl_beam4_variant(model):
    text = io.apdl_input(model, element="BEAM4")
    assert "ET,1,BEAM4" in text and "SECTYPE" not in text
    with pytest.raises(ValueError, match="BEAM188"):
        io.apdl_input(model, element="BEAM3")


# =========================================================================== OpenSees
def _opensees_available():
    """In a subprocess: importing openseespy can fail with RuntimeError (missing BLAS) and
    prints at interpreter exit, so it is kept out of the test process."""
    import importlib.util

    if importlib.util.find_spec("openseespy") is None:
        return False
    r = subprocess.run([sys.executable, "-c", "import openseespy.opensees"], capture_output=True, timeout=120)
    return r.returncode == 0


def test_opensees_script_matches_jaxplat(design, model, tmp_path):
    if not _opensees_available():
        pytest.skip("openseespy not installed or not importable (optional test-only tool)")
    path = io.export_opensees(design, tmp_path / "platform_opensees.py")
    r = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("{")][-1]
    f = json.loads(line)["frequencies_hz"]
    # measured: ~1e-9 relative (consistent mass incl. torsional inertia, see docs/export.md)
    np.testing.assert_allclose(f, model["frequencies_hz"], rtol=1e-6)


@pytest.mark.parametrize("coverage", ["full", "partial"])
def test_timoshenko_export_rebuilds_in_opensees(coverage, tmp_path):
    """Measured with OpenSeesPy 3.7.1 (ElasticTimoshenkoBeam): 1.5e-5 (full coverage) and
    4.8e-6 (patches on 20-70 % of each piezo beam) relative; the target is 0.2 %."""
    if not _opensees_available():
        pytest.skip("openseespy not installed or not importable (optional test-only tool)")
    d = paper_design(beam_theory="timoshenko")
    if coverage == "partial":
        d = _partial(d)
    path = io.export_opensees(d, tmp_path / "platform_opensees.py")
    r = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith("{")][-1])
    np.testing.assert_allclose(out["frequencies_hz"], out["jaxplat_frequencies_hz"], rtol=1e-4)


def test_timoshenko_sections_in_the_neutral_model():
    d = paper_design(beam_theory="timoshenko")
    m = io.model_dict(d, frequencies=False)
    assert m["beam_theory"] == "timoshenko"
    el = m["elements"][0]  # beam 1: bare aluminium 20 x 5 mm
    w, h = float(d.sections.width[0]), float(d.sections.thickness[0])
    G, rho = float(d.aluminium.G), float(d.aluminium.rho)
    assert el["GAy"] == pytest.approx(5 / 6 * G * w * h, rel=1e-12)
    assert el["GAz"] == pytest.approx(5 / 6 * G * w * h, rel=1e-12)
    assert sorted([el["rhoIy"], el["rhoIz"]]) == pytest.approx(sorted([rho * w * h**3 / 12, rho * h * w**3 / 12]))
    text = io.opensees_script(m)
    assert "BEAM_THEORY = 'timoshenko'" in text and "ElasticTimoshenkoBeam" in text
    assert f"SECCONTROL,{el['GAz']!r},{el['GAy']!r}" in io.apdl_input(m)


def test_opensees_script_text(model):
    text = io.opensees_script(model)
    compile(text, "platform_opensees.py", "exec")
    assert text.count("\n    (") >= 45  # 25 nodes + 20 elements
    assert "rigidLink" in text and '"-cMass"' in text and "eigen" in text
    assert "SUPPORTS = [22, 23, 24, 25]" in text
    assert "RIGID_LINKS = [(1, 2), (1, 3), (1, 4), (1, 5)]" in text


def test_partial_coverage_is_split_for_uniform_element_codes(design):
    m = io.model_dict(_partial(design), frequencies=False)
    nodes, els = io.uniform_pieces(m)
    assert len(els) == 20 + 8 * 2 and len(nodes) == 25 + 8 * 2
    pieces = [e for e in els if e["source"] == 5]
    assert [p["L"] for p in pieces] == pytest.approx([0.011, 0.0275, 0.0165])
    assert pieces[1]["EA"] > pieces[0]["EA"] == pieces[2]["EA"]


# =========================================================================== NPZ / state space
def test_npz_round_trip_and_object_rejection(tmp_path):
    a = np.arange(6.0).reshape(2, 3)
    p = io.save_npz(tmp_path / "x.npz", a=a, names=np.array(["u1", "u2"]))
    d = io.load_npz(p)
    np.testing.assert_array_equal(d["a"], a)
    assert d["names"].tolist() == ["u1", "u2"]
    with pytest.raises(ValueError, match="dtype=object"):
        io.save_npz(tmp_path / "y.npz", bad=np.array([{"a": 1}, None], dtype=object))
    evil = tmp_path / "evil.npz"
    np.savez(evil, ok=a, obj=np.array([{"a": 1}, [1, 2]], dtype=object))
    with pytest.raises(ValueError, match="object array"):
        io.load_npz(evil)


@pytest.mark.parametrize("suffix", [".npz", ".mat"])
def test_statespace_round_trip(toy_plant, tmp_path, suffix):
    psd = 5e-4 * np.eye(2)
    p = io.save_statespace(tmp_path / f"plant{suffix}", toy_plant, noise_psd=psd)
    plant, extra = io.load_statespace(p)
    assert_trees_allclose(plant, toy_plant, rtol=0, atol=0)
    np.testing.assert_array_equal(extra["noise_psd"], psd)


def test_to_control(toy_plant):
    control = pytest.importorskip("control")
    sys_ = io.to_control(toy_plant)
    assert isinstance(sys_, control.StateSpace)
    assert sys_.ninputs == toy_plant.n_inputs + toy_plant.n_disturbances
    assert sys_.noutputs == toy_plant.n_outputs
    assert sys_.input_labels == ["u1", "u2", "w1", "w2"]
    np.testing.assert_array_equal(sys_.B[:, 2:], np.asarray(toy_plant.E))


# =========================================================================== design.json
def test_design_json_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    d = paper_design(n_sub=2)
    p = d.piezo
    d = d.replace(
        piezo=PiezoLayout(thickness=p.thickness * (1 + 0.1 * rng.random(8)), start=p.start + 0.01 * rng.random(8),
                          extent=p.extent * 0.9, gc=p.gc * 3.3, beams=p.beams),
        geometry=d.geometry.__class__(
            radius=d.geometry.radius * (1 + 0.01 * rng.standard_normal(4)),
            rwa_height=d.geometry.rwa_height * np.pi / 3,
            fold_angle=d.geometry.fold_angle + rng.standard_normal(4) / 7,
            vertical_lengths=d.geometry.vertical_lengths * (1 + 0.01 * rng.random((4, 3))),
            horizontal_lengths=d.geometry.horizontal_lengths,
        ),
    )
    back = io.load_design(io.save_design(d, tmp_path / "design.json"))
    assert_trees_allclose(back, d, rtol=0, atol=0)  # exact
    assert back.n_sub == 2 and back.piezo.beams == d.piezo.beams


def test_design_dict_static_fields_and_errors():
    d = paper_design()
    four = PiezoLayout(thickness=d.piezo.thickness[:4], start=d.piezo.start[:4], extent=d.piezo.extent[:4],
                       gc=d.piezo.gc, beams=(5, 6, 13, 14))
    d4 = d.replace(piezo=four)
    dd = io.design_to_dict(d4)
    assert dd["piezo"]["beams"] == [5, 6, 13, 14] and dd["n_sub"] == 1
    back = io.design_from_dict(json.loads(json.dumps(dd)))
    assert back.piezo.beams == (5, 6, 13, 14)
    assert_trees_allclose(back, d4, rtol=0, atol=0)
    bad = json.loads(json.dumps(dd))
    bad["piezo"]["thicknes"] = bad["piezo"].pop("thickness")
    with pytest.raises(ValueError, match="thicknes"):
        io.design_from_dict(bad)
    bad = json.loads(json.dumps(dd))
    del bad["rwa"]
    with pytest.raises(ValueError, match="missing section 'rwa'"):
        io.design_from_dict(bad)


def test_export_statespace_carries_the_performance_outputs_with_units(tmp_path):
    """``jaxplat export statespace``: beside A, B, C, E the rows of the RWA translation and of the force into the
    base, named with their units; statically the base carries the force applied at the RWA (equilibrium, to the
    truncation of the 6-mode plant) and the RWA moves along it."""
    from jaxplat.app.cli import main

    out = tmp_path / "p.npz"
    assert main(["export", "statespace", "--out", str(out), "-q"]) == 0
    z = np.load(out)
    assert list(z["z_names"]) == ["rwa_x", "rwa_y", "rwa_z", "base_fx", "base_fy", "base_fz"]
    assert list(z["z_units"]) == ["m"] * 3 + ["N"] * 3 and list(z["output_units"]) == ["V"] * 8
    assert list(z["input_units"]) == ["V"] * 8 + ["N"] * 3
    g = -z["Cz"] @ np.linalg.solve(z["A"], z["E"])  # static gain from the force at the RWA
    np.testing.assert_allclose(g[3:], np.eye(3), atol=0.03)
    assert np.all(np.diag(g[:3]) > 0) and np.max(np.abs(g[:3] - np.diag(np.diag(g[:3])))) < 1e-3 * np.min(np.diag(g[:3]))
