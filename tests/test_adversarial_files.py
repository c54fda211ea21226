"""Adversarial pass, round three (issue 27): every file that comes from outside is hostile
until checked.

Categories: ownership under ``--overwrite`` (a planted ``run.json``), ``--out`` against
``--from``, the one writer (links, ``.mat``, a file-size limit), the validated readers of
``--from`` runs (``controller.npz``, ``design.json``, ``config.json``, ``summary.json``)
and the silent acceptances.  Each case ends in exit 2 with one line naming the file, key
or option, or in a correct result; nothing outside ``--out`` or the export target is
created, replaced or removed.
"""

import hashlib
import io as _io
import json
import os
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_adversarial import _one_line  # one error line, no traceback
from test_adversarial_runs import _fake, _run, _stages, _writes

from jaxplat import io
from jaxplat.app import config as cfgmod
from jaxplat.app.cli import main
from jaxplat.app.studies.outputs import OUTPUTS, owned_name
from jaxplat.design import paper_design
from jaxplat.errors import ConfigError, DesignError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _no_git(monkeypatch):
    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")


def _sha(path):
    return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _tree(root):
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() and not p.is_symlink() else None)
            for p in sorted(Path(root).rglob("*"))}


# =========================================================================== 1. ownership under --overwrite
def test_a_planted_run_json_cannot_get_git_head_deleted(capsys, tmp_path, monkeypatch):
    """The exploit: checksums alone, of files of known content (``.git/HEAD``)."""
    out = tmp_path / "repo"
    (out / ".git" / "refs").mkdir(parents=True)
    (out / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (out / ".git" / "config").write_text("[core]\n")
    (out / "README.md").write_text("# mine\n")
    planted = {rel: _sha(out / rel) for rel in (".git/HEAD", ".git/config", "README.md")}
    (out / "run.json").write_text(json.dumps({"status": "ok", "checksums": planted}))
    before = _tree(out)
    _fake(monkeypatch, "rwa", _writes("sweep.npz"))
    rc, err = _run(capsys, "run", "rwa", "--out", str(out), "--overwrite", "-q")
    assert rc == 0, err
    after = _tree(out)
    for rel in (".git", ".git/HEAD", ".git/config", ".git/refs", "README.md"):
        assert after[rel] == before[rel], rel


def test_a_planted_checksum_of_a_user_file_with_a_study_like_folder_is_kept(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / "data" / "deep").mkdir(parents=True)
    (out / "data" / "deep" / "x.png").write_bytes(b"png of mine")
    (out / "notes.json").write_text("{}")
    (out / "empty_of_mine").mkdir()
    sums = {"data/deep/x.png": _sha(out / "data/deep/x.png"), "notes.json": _sha(out / "notes.json"),
            "empty_of_mine/gone.txt": "sha256:00"}
    (out / "run.json").write_text(json.dumps({"status": "ok", "checksums": sums}))
    _fake(monkeypatch, "paper", _writes("plant.npz"))
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "--overwrite", "-q")
    assert rc == 0, err
    assert (out / "data" / "deep" / "x.png").read_bytes() == b"png of mine"
    assert (out / "notes.json").exists() and (out / "empty_of_mine").is_dir()


def test_a_planted_checksum_of_a_study_name_in_a_user_folder_is_kept(capsys, tmp_path, monkeypatch):
    """``controllers/*.npz`` is a study's name only one level down; ``a/controllers/x.npz`` is not."""
    out = tmp_path / "out"
    (out / "a" / "controllers").mkdir(parents=True)
    (out / "a" / "controllers" / "x.npz").write_bytes(b"mine")
    (out / "run.json").write_text(json.dumps({"checksums": {"a/controllers/x.npz": _sha(out / "a/controllers/x.npz")}}))
    _fake(monkeypatch, "controllers", _writes("table.md"))
    assert _run(capsys, "run", "controllers", "--out", str(out), "--overwrite", "-q")[0] == 0
    assert (out / "a" / "controllers" / "x.npz").read_bytes() == b"mine"


def test_the_output_manifest_names_no_user_file():
    for rel in (".git/HEAD", "README.md", "notes.txt", "data/raw.csv", "a/summary.json", "controllers/x.txt",
                "controllers/sub/x.npz", "../summary.json", "x.png"):
        assert not owned_name(rel), rel
    for rel in ("summary.json", "run.json", "config.json", "plant_eval.npz", "controllers/lqg.npz", "sweep.npz"):
        assert owned_name(rel), rel
    assert not owned_name("sweep.npz", ("paper",)) and owned_name("sweep.npz", ("rwa",))


def test_every_literal_output_name_of_a_study_is_in_its_manifest():
    """Each ``out / "NAME"`` a study module writes is a name of its kind's manifest (a name
    outside it would be kept by a later ``--overwrite``); f-string names are checked by the
    real runs (``assert_owned``)."""
    import re

    for kind in OUTPUTS:
        src = (ROOT / "jaxplat" / "app" / "studies" / f"{kind}.py").read_text()
        names = re.findall(r'out / "([^"]+)"', src) + [f"{a}/x.npz" for a in re.findall(r'out / "([^"]+)" / f"', src)]
        assert names, kind
        for n in names:
            if "." in n:  # a file (``out / "controllers"`` alone is the folder)
                assert owned_name(n, (kind,)), (kind, n)


def assert_owned(out):
    """Every file a finished run wrote is in its kind's output manifest (used by real-run tests)."""
    run = json.loads((Path(out) / "run.json").read_text())
    kind = run["experiment"]["kind"]
    stray = [rel for rel in [*run["checksums"], "run.json"] if not owned_name(rel, (kind,))]
    assert not stray, (kind, stray)


# =========================================================================== 2. --out against --from
def _controllers_run(tmp_path, name="ctl", N=2, nc=3, p=8, **over):
    """A directory shaped like a finished ``jaxplat run controllers`` (config.json + controller.npz)."""
    d = tmp_path / name
    d.mkdir()
    cfg = cfgmod.resolved_config(cfgmod.load_config("controllers"))
    (d / "config.json").write_text(json.dumps(cfg))
    arrs = dict(Ac=np.zeros((N, nc, nc)), Bc=np.zeros((N, nc, p)), Cc=np.zeros((N, p, nc)), Dc=np.zeros((N, p, p)),
                tau=np.float64(1.27e-4), delay_steps_inside=np.int64(0))
    arrs.update(over)
    np.savez(d / "controller.npz", **arrs)
    (d / "plant_eval.npz").write_bytes(b"the run's plant")
    return d


@pytest.mark.parametrize("where", ["equal", "inside", "containing", "link_to_it"])
def test_out_equal_inside_or_containing_from_is_refused(capsys, tmp_path, where):
    src = _controllers_run(tmp_path)
    out = {"equal": src, "inside": src / "mc", "containing": tmp_path, "link_to_it": tmp_path / "lnk"}[where]
    if where == "link_to_it":
        out.symlink_to(src)
    before = _tree(src)
    rc, err = _run(capsys, "run", "montecarlo", "--from", str(src), "--out", str(out), "--overwrite", "-q")
    line = _one_line(err)
    assert rc == 2 and "--from" in line and "--out" in line, line
    assert _tree(src) == before and not _stages(src)


def test_from_an_empty_name_is_refused(capsys, tmp_path):
    rc, err = _run(capsys, "run", "montecarlo", "--from", "", "--out", str(tmp_path / "o"), "-q")
    assert rc == 2 and "--from ''" in _one_line(err)
    assert not (tmp_path / "o").exists()


# =========================================================================== 3. the one writer
def test_plot_overwrite_never_writes_through_a_link_in_out(capsys, tmp_path):
    out = tmp_path / "figs"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / "geometry.png").symlink_to(victim)
    rc, err = _run(capsys, "plot", "geometry", "--out", str(out), "--overwrite", "-q")
    assert rc == 0, err
    assert victim.read_text() == "precious"
    assert not (out / "geometry.png").is_symlink() and (out / "geometry.png").read_bytes()[:4] == b"\x89PNG"


def test_plot_overwrite_never_creates_the_target_of_a_dangling_link(capsys, tmp_path):
    out = tmp_path / "figs"
    out.mkdir()
    (out / "geometry.png").symlink_to(tmp_path / "elsewhere" / "made.png")
    (tmp_path / "elsewhere").mkdir()
    assert _run(capsys, "plot", "geometry", "--out", str(out), "--overwrite", "-q")[0] == 0
    assert not (tmp_path / "elsewhere" / "made.png").exists() and (out / "geometry.png").is_file()


@pytest.mark.parametrize("argv,needle", [
    (["plot", "geometry", "--out", ""], "--out ''"),
    (["export", "json", "--out", ""], "--out ''"),
], ids=["plot", "export"])
def test_an_empty_out_is_refused(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    rc, err = _run(capsys, *argv)
    assert rc == 2 and needle in _one_line(err)
    assert list(tmp_path.iterdir()) == []


def test_plot_out_a_dangling_link_is_refused(capsys, tmp_path):
    (tmp_path / "figs").symlink_to(tmp_path / "nowhere")
    rc, err = _run(capsys, "plot", "geometry", "--out", str(tmp_path / "figs"))
    assert rc == 2 and "does not exist" in _one_line(err) and not (tmp_path / "nowhere").exists()


def _small_plant():
    from jaxplat.plant.statespace import Plant

    return Plant(np.array([[0.0, 1.0], [-1.0, -0.1]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]),
                 np.array([[0.0], [1.0]]))


@pytest.mark.parametrize("suffix", [".mat", ".npz"])
def test_a_failed_state_space_write_keeps_the_good_file(tmp_path, monkeypatch, suffix):
    """The writer raises half-way (a full disk, a file-size limit): the previous file is intact."""
    path = tmp_path / f"p{suffix}"
    io.save_statespace(path, _small_plant())
    good = path.read_bytes()

    def half(f, *a, **k):
        f.write(b"truncated")
        raise OSError(27, "File too large")

    if suffix == ".mat":
        monkeypatch.setattr("scipy.io.savemat", half)
    else:
        monkeypatch.setattr(np, "savez_compressed", half)
    with pytest.raises(OSError):
        io.save_statespace(path, _small_plant())
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.slow  # two JAX processes (about 25 s each on the 2-core machine); the default tier has the
@pytest.mark.timeout(300)  # in-process case above (test_a_failed_state_space_write_keeps_the_good_file)
def test_a_file_size_limit_never_truncates_an_export(tmp_path):
    """``ulimit -f``: the export fails in one line, the previous ``.mat`` is intact."""
    path = tmp_path / "p.mat"
    env = {**os.environ, "JAXPLAT_NO_GIT": "1"}
    cmd = [sys.executable, "-m", "jaxplat", "export", "statespace", "--out", str(path), "-q"]
    assert subprocess.run(cmd, env=env, capture_output=True, timeout=240).returncode == 0
    good = path.read_bytes()
    limit = len(good) // 2
    capped = [sys.executable, "-c", "import os, resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, "
              f"({limit}, {limit})); os.execv(sys.executable, sys.argv[1:])", *cmd]
    p = subprocess.run(capped, env=env, capture_output=True, text=True, timeout=240)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr[-2000:]
    assert path.read_bytes() == good and [q.name for q in tmp_path.iterdir()] == ["p.mat"]


# =========================================================================== 4. validated readers (--from)
def _npz_bytes(**arrays):
    b = _io.BytesIO()
    np.savez(b, **arrays)
    return b.getvalue()


def _lie_about_size(data: bytes, member: str, size: int) -> bytes:
    """A zip whose local and central headers claim ``size`` inflated bytes for ``member``."""
    out = bytearray(data)
    info = zipfile.ZipFile(_io.BytesIO(data)).getinfo(member)
    struct.pack_into("<I", out, info.header_offset + 22, size)  # local header: uncompressed size
    cd = out.find(b"PK\x01\x02")
    while cd >= 0:  # central directory entries: uncompressed size at +24, name length at +28, name at +46
        name_len = struct.unpack_from("<H", out, cd + 28)[0]
        if bytes(out[cd + 46:cd + 46 + name_len]) == member.encode():
            struct.pack_into("<I", out, cd + 24, size)
        cd = out.find(b"PK\x01\x02", cd + 4)
    return bytes(out)


def _npy_header_claiming(shape) -> bytes:
    b = _io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return b.getvalue() + b"\x00" * 64


def _zip(**members) -> bytes:
    b = _io.BytesIO()
    with zipfile.ZipFile(b, "w") as z:
        for k, v in members.items():
            z.writestr(k + ".npy", v)
    return b.getvalue()


_GOOD = dict(Ac=np.zeros((2, 3, 3)), Bc=np.zeros((2, 3, 8)), Cc=np.zeros((2, 8, 3)), Dc=np.zeros((2, 8, 8)),
             tau=np.float64(1.27e-4), delay_steps_inside=np.int64(0))
BAD_CONTROLLERS = [
    ("tau_array", dict(_GOOD, tau=np.array([1e-4, 2e-4])), "tau"),
    ("tau_zero", dict(_GOOD, tau=np.float64(0.0)), "tau = 0.0"),
    ("tau_negative", dict(_GOOD, tau=np.float64(-1e-4)), "tau = -0.0001"),
    ("tau_huge", dict(_GOOD, tau=np.float64(1e6)), "tau = 1000000.0"),
    ("tau_nan", dict(_GOOD, tau=np.float64(np.nan)), "tau = nan"),
    ("tau_text", dict(_GOOD, tau=np.array("1e-4")), "tau: dtype"),
    ("delay_array", dict(_GOOD, delay_steps_inside=np.array([1, 2])), "delay_steps_inside"),
    ("delay_fraction", dict(_GOOD, delay_steps_inside=np.float64(2.7)), "delay_steps_inside: dtype"),
    ("delay_too_many", dict(_GOOD, delay_steps_inside=np.int64(100)), "delay_steps_inside = 100"),
    ("delay_negative", dict(_GOOD, delay_steps_inside=np.int64(-1)), "delay_steps_inside = -1"),
    ("Ac_strings", dict(_GOOD, Ac=np.full((2, 3, 3), "x")), "Ac: dtype"),
    ("Ac_complex", dict(_GOOD, Ac=np.zeros((2, 3, 3), complex)), "Ac: dtype complex128"),
    ("Ac_nan", dict(_GOOD, Ac=np.full((2, 3, 3), np.nan)), "Ac holds non-finite"),
    ("Ac_2d", dict(_GOOD, Ac=np.zeros((3, 3))), "Ac: shape (3, 3)"),
    ("Bc_4_pairs", dict(_GOOD, Bc=np.zeros((2, 3, 4))), "Bc has shape (2, 3, 4)"),
    ("Dc_other_period", dict(_GOOD, Dc=np.zeros((3, 8, 8))), "Dc has shape (3, 8, 8)"),
    ("N_zero", dict(_GOOD, Ac=np.zeros((0, 3, 3)), Bc=np.zeros((0, 3, 8)), Cc=np.zeros((0, 8, 3)),
                    Dc=np.zeros((0, 8, 8))), "0 fast steps"),
    ("no_Cc", {k: v for k, v in _GOOD.items() if k != "Cc"}, "no array 'Cc'"),
]


@pytest.mark.parametrize("arrays,needle", [(a, n) for _, a, n in BAD_CONTROLLERS], ids=[i for i, _, _ in BAD_CONTROLLERS])
def test_a_bad_controller_npz_is_refused_by_the_reader(tmp_path, arrays, needle):
    """The readers ``load_run_controller`` calls (the end-to-end cases below go through the CLI)."""
    p = tmp_path / "controller.npz"
    p.write_bytes(_npz_bytes(**arrays))
    with pytest.raises(ConfigError) as e:
        io.controller_from_arrays(io.read_npz(p, io.CONTROLLER_SPEC, "controller.npz"), 8, "controller.npz")
    assert needle in str(e.value) and "controller.npz" in str(e.value) and "\n" not in str(e.value), str(e.value)


_END_TO_END = ("tau_huge", "delay_fraction", "Bc_4_pairs", "Ac_complex")


@pytest.mark.parametrize("arrays,needle", [(a, n) for i, a, n in BAD_CONTROLLERS if i in _END_TO_END],
                         ids=[i for i, _, _ in BAD_CONTROLLERS if i in _END_TO_END])
def test_a_bad_controller_npz_is_one_line_before_any_work(capsys, tmp_path, arrays, needle):
    src = _controllers_run(tmp_path)
    (src / "controller.npz").write_bytes(_npz_bytes(**arrays))
    rc, err = _run(capsys, "run", "montecarlo", "--from", str(src), "--out", str(tmp_path / "mc"), "-q")
    line = _one_line(err)
    assert rc == 2 and "controller.npz" in line and needle in line, line
    assert json.loads((tmp_path / "mc" / "run.json").read_text())["status"] == "failed"


CRAFTED = [
    ("header_1TiB", lambda: _zip(**{k: _npz_member(v) for k, v in _GOOD.items() if k != "Ac"},
                                 Ac=_npy_header_claiming((1 << 17, 1024, 1024))), "Ac: shape (131072, 1024, 1024)"),
    ("declares_3_4GB", lambda: _lie_about_size(_npz_bytes(**_GOOD), "Ac.npy", 3_400_000_000), "once inflated"),
    ("object_array", lambda: _npz_bytes(**dict(_GOOD, Ac=np.array([{"x": 1}], dtype=object))), "object array"),
    ("not_a_zip", lambda: b"\x00garbage" * 100, "not a readable .npz"),
    ("empty", lambda: b"", "not a readable .npz"),
    ("truncated", lambda: _npz_bytes(**_GOOD)[:300], "not a readable .npz"),
]


def _npz_member(a):
    b = _io.BytesIO()
    np.save(b, a)
    return b.getvalue()


@pytest.mark.parametrize("make,needle", [(m, n) for _, m, n in CRAFTED], ids=[i for i, _, _ in CRAFTED])
def test_a_crafted_controller_npz_is_refused_before_it_is_inflated(tmp_path, make, needle):
    p = tmp_path / "controller.npz"
    p.write_bytes(make())
    with pytest.raises(ConfigError, match=None) as e:
        io.read_npz(p, io.CONTROLLER_SPEC, "controller.npz")
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_a_crafted_pickle_never_runs(tmp_path):
    import pickle

    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    member = _io.BytesIO()
    np.lib.format.write_array_header_1_0(member, {"descr": "|O", "fortran_order": False, "shape": (1,)})
    member.write(pickle.dumps([Boom()]))
    p = tmp_path / "controller.npz"
    p.write_bytes(_zip(**{k: _npz_member(v) for k, v in _GOOD.items() if k != "Ac"}, Ac=member.getvalue()))
    with pytest.raises(ConfigError, match="object array"):
        io.read_npz(p, io.CONTROLLER_SPEC)
    with pytest.raises(ConfigError, match="object array"):
        io.load_npz(p)
    assert not (tmp_path / "pwned").exists()


def test_a_too_large_controller_npz_is_refused_by_its_size(tmp_path):
    p = tmp_path / "controller.npz"
    with open(p, "wb") as f:  # sparse: no disk used
        f.truncate(io.runfiles.MAX_NPZ_BYTES + 1)
    with pytest.raises(ConfigError, match="too large"):
        io.read_npz(p, io.CONTROLLER_SPEC)


@pytest.mark.parametrize("kind", ["fifo", "directory"])
def test_a_controller_npz_that_is_not_a_file(capsys, tmp_path, kind):
    src = _controllers_run(tmp_path)
    (src / "controller.npz").unlink()
    os.mkfifo(src / "controller.npz") if kind == "fifo" else (src / "controller.npz").mkdir()
    rc, err = _run(capsys, "run", "montecarlo", "--from", str(src), "--out", str(tmp_path / "mc"), "-q")
    assert rc == 2 and "controller.npz" in _one_line(err)


def test_a_valid_crafted_controller_passes_the_reader(tmp_path):
    from jaxplat.app.studies.common import load_run_controller

    src = _controllers_run(tmp_path, delay_steps_inside=np.int64(0))
    r = load_run_controller(src)
    assert r["comp"].Ac.shape == (2, 3, 3) and r["delay_inside"] == 0 and float(r["comp"].tau) == 1.27e-4


def _robust_run(tmp_path, design_dict):
    d = _controllers_run(tmp_path, name="rob")
    cfg = cfgmod.resolved_config(cfgmod.load_config("robust"))
    (d / "config.json").write_text(json.dumps(cfg))
    (d / "design.json").write_text(design_dict if isinstance(design_dict, str) else json.dumps(design_dict))
    return d


def _design_dict(**changes):
    d = io.design_to_dict(paper_design())
    for dotted, v in changes.items():
        part, _, key = dotted.partition(".")
        if key:
            d[part][key] = v
        else:
            d[part] = v
    return d


BAD_DESIGNS = [
    ("deep", lambda: "[" * 100_000 + "]" * 100_000, "nested more than"),
    ("four_pairs", lambda: _design_dict(**{"piezo.beams": [5, 6, 7, 8],
                                           "piezo.thickness": [1e-3] * 4, "piezo.start": [0.0] * 4,
                                           "piezo.extent": [1.0] * 4}), "piezo.beams = [5, 6, 7, 8]"),
    ("n_sub_fraction", lambda: _design_dict(n_sub=2.9), "n_sub must be an integer, got 2.9"),
    ("n_sub_65", lambda: _design_dict(n_sub=65), "n_sub must be an integer in 1..64, got 65"),
    ("n_sub_bool", lambda: _design_dict(n_sub=True), "n_sub must be an integer, got True"),
    ("radius_1e-9", lambda: _design_dict(**{"geometry.radius": [1e-9] * 4}), "the geometry collapses"),
    ("beams_through_each_other", lambda: _design_dict(**{"geometry.radius": [0.02] * 4}), "beams overlap"),
    ("nan_constant", lambda: json.dumps(_design_dict()).replace('"schema_version": 1', '"schema_version": NaN'),
     "NaN is not a JSON value"),
    ("duplicate_key", lambda: json.dumps(_design_dict())[:-1] + ', "n_sub": 1}', "given twice"),
    ("beams_text", lambda: _design_dict(**{"piezo.beams": "56781314"}), "must be a list of integers"),
    ("negative_width", lambda: _design_dict(**{"sections.width": [-1.0] * 20}), "sections.width must be > 0"),
]


@pytest.mark.parametrize("make,needle", [(m, n) for i, m, n in BAD_DESIGNS if i != "four_pairs"],
                         ids=[i for i, _, _ in BAD_DESIGNS if i != "four_pairs"])
def test_a_bad_design_json_is_refused_by_its_reader(tmp_path, make, needle):
    p = tmp_path / "design.json"
    v = make()
    p.write_text(v if isinstance(v, str) else json.dumps(v))
    with pytest.raises(ConfigError) as e:
        io.load_design(p)
    assert needle in str(e.value) and "\n" not in str(e.value), str(e.value)


_DESIGN_END_TO_END = ("deep", "four_pairs", "radius_1e-9")


@pytest.mark.parametrize("make,needle", [(m, n) for i, m, n in BAD_DESIGNS if i in _DESIGN_END_TO_END],
                         ids=[i for i, _, _ in BAD_DESIGNS if i in _DESIGN_END_TO_END])
def test_a_bad_design_json_of_a_robust_run_is_one_line(capsys, tmp_path, make, needle):
    src = _robust_run(tmp_path, make())
    rc, err = _run(capsys, "run", "montecarlo", "--from", str(src), "--out", str(tmp_path / "mc"), "-q")
    line = _one_line(err)
    assert rc == 2 and needle in line, line


def test_a_huge_design_json_is_refused_unread(tmp_path):
    p = tmp_path / "design.json"
    with open(p, "wb") as f:
        f.truncate(1 << 30)  # 1 GiB, sparse
    with pytest.raises(ConfigError, match="too large"):
        io.load_design(p)


def test_the_same_geometry_rule_for_set_and_design_json(tmp_path):
    """``--set design.geometry.radius=1e-9`` and a design with it are refused alike (the one rule)."""
    from jaxplat.structure.validity import check_platform

    with pytest.raises(ConfigError, match="the geometry collapses"):
        cfgmod.design_from_config(cfgmod.apply_overrides(cfgmod.validate_config({}), ["design.geometry.radius=1e-9"]))
    import dataclasses

    import jax.numpy as jnp

    d = paper_design()
    bad = dataclasses.replace(d, geometry=dataclasses.replace(d.geometry, radius=jnp.full(4, 1e-9)))
    with pytest.raises(DesignError, match="the geometry collapses"):
        check_platform(bad)
    assert check_platform(d) is d


@pytest.mark.parametrize("summary,needle", [
    ({}, "no controller_final"),
    ({"controller_final": {"r": "1e-3", "noise": 1.0, "input_noise": 1.0, "rolloff_hz": 500.0}}, "controller_final.r"),
    ({"controller_final": {"r": 1e-3, "noise": [1.0, 2.0], "input_noise": 1.0, "rolloff_hz": 500.0}},
     "controller_final.noise"),
], ids=["missing", "text", "array"])
def test_robust_load_run_checks_summary_json(tmp_path, summary, needle):
    from jaxplat.app.studies.robust import load_run

    src = _robust_run(tmp_path, _design_dict())
    cfg = json.loads((src / "config.json").read_text())
    cfg["robust"]["controller"] = "h2"
    (src / "config.json").write_text(json.dumps(cfg))
    (src / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ConfigError, match=needle):
        load_run(src)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_mutated_npz_bytes_are_read_or_refused_never_crash(tmp_path, data):
    """Property: any byte-level mutation of a valid controller.npz is read or refused with a ConfigError."""
    good = bytearray(_npz_bytes(**_GOOD))
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(good) - 1))
        good[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(good)))
    p = tmp_path / "m.npz"
    p.write_bytes(bytes(good[:cut]))
    try:
        arrs = io.read_npz(p, io.CONTROLLER_SPEC)
        io.controller_from_arrays(arrs, 8, "m.npz")
    except ConfigError as e:
        assert "\n" not in str(e)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=5),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4),
                    max_leaves=20))
def test_any_json_as_design_json_is_a_design_or_one_config_error(tmp_path, value):
    p = tmp_path / "design.json"
    p.write_text(json.dumps(value))
    with pytest.raises(ConfigError):
        io.load_design(p)


# =========================================================================== 5. silent acceptances
@pytest.mark.slow  # builds the paper problem (about 40 s under load on the 2-core machine) before the check
def test_montecarlo_time_simulation_length_is_checked_before_the_work(capsys, tmp_path):
    rc, err = _run(capsys, "run", "montecarlo", "--out", str(tmp_path / "mc"), "-q", "--set", "montecarlo.plant=design",
                   "--set", "montecarlo.sim_seconds=600")  # 600 s at the paper's tau = 0.127 ms: 4.7e6 samples
    line = _one_line(err)
    assert rc == 2 and "montecarlo.sim_seconds" in line and "output samples" in line, line


def test_export_statespace_with_more_modes_than_the_design_has(capsys, tmp_path):
    rc, err = _run(capsys, "export", "statespace", "--out", str(tmp_path / "p.npz"), "--set",
                   "controller.n_modes=150")
    line = _one_line(err)
    assert rc == 2 and "controller.n_modes = 150" in line and "only 102 modes" in line, line
    assert not (tmp_path / "p.npz").exists()


@pytest.mark.parametrize("cmd", ["config", "run"])
def test_a_missing_toml_named_like_a_builtin_is_not_the_builtin(capsys, tmp_path, monkeypatch, cmd):
    monkeypatch.chdir(tmp_path)
    argv = ["config", "paper.toml"] if cmd == "config" else ["run", "paper.toml", "--out", "o"]
    rc, err = _run(capsys, *argv)
    line = _one_line(err)
    assert rc == 2 and "paper.toml: no such file" in line and "named 'paper'" in line, line
    assert not (tmp_path / "o").exists()


def test_a_full_disk_at_the_final_run_json_says_where_the_run_is(capsys, tmp_path, monkeypatch):
    from jaxplat.app import rundir

    real = rundir.write_text

    def full(path, text):
        if Path(path).name == "run.json" and '"status": "ok"' in text:
            raise OSError(28, "No space left on device", str(path))
        return real(path, text)

    monkeypatch.setattr(rundir, "write_text", full)
    _fake(monkeypatch, "paper", _writes("plant.npz"))
    out = tmp_path / "out"
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    line = _one_line(err)
    (stage,) = _stages(out)
    assert rc == 2 and "No space left" in line and stage in line, line
    rec = json.loads((Path(stage) / "run.json").read_text())
    assert rec["status"] == "ok" and rec["moved_into_out"] is False and rec["lies_in"] == stage
    assert (Path(stage) / "summary.json").exists() and (Path(stage) / "plant.npz").exists()
    monkeypatch.setattr(rundir, "write_text", real)
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    line = _one_line(err)
    assert rc == 2 and "staging directory of another run" in line and os.path.basename(stage) in line, line


@pytest.mark.parametrize("suffix", [".mat", ".npz"])
@pytest.mark.parametrize("bad,needle", [
    (dict(A=np.zeros((2, 3))), "inconsistent shapes"),
    (dict(B=np.full((2, 1), np.inf)), "B must be a 2-D array of finite real numbers"),
    (dict(C=np.zeros((1, 3))), "inconsistent shapes"),
    (dict(E=np.full((2, 1), "x")), "E must be a 2-D array of finite real numbers"),
], ids=["A_not_square", "B_inf", "C_columns", "E_text"])
def test_a_bad_state_space_file_is_one_line(tmp_path, suffix, bad, needle):
    from scipy.io import savemat

    p = _small_plant()
    arrs = dict(A=np.asarray(p.A), B=np.asarray(p.B), C=np.asarray(p.C), E=np.asarray(p.E), **{})
    arrs.update(bad)
    path = tmp_path / f"p{suffix}"
    savemat(path, arrs) if suffix == ".mat" else np.savez(path, **arrs)
    with pytest.raises(ConfigError, match=needle):
        io.load_statespace(path)


def test_a_mat_that_is_not_one_is_one_line(tmp_path):
    path = tmp_path / "p.mat"
    path.write_bytes(b"MATLAB 5.0 but not really" * 10)
    with pytest.raises(ConfigError, match="p.mat"):
        io.load_statespace(path)


def test_plot_overwrite_never_writes_into_a_planted_fifo_or_through_a_link_to_a_device(capsys, tmp_path):
    """A FIFO would block the writer forever; a link to a device would overwrite it."""
    out = tmp_path / "figs"
    out.mkdir()
    os.mkfifo(out / "geometry.png")
    rc, err = _run(capsys, "plot", "geometry", "--out", str(out), "--overwrite", "-q")
    assert rc == 2 and "not a regular file" in _one_line(err)
    (out / "geometry.png").unlink()
    (out / "geometry.png").symlink_to("/dev/null")
    assert _run(capsys, "plot", "geometry", "--out", str(out), "--overwrite", "-q")[0] == 0
    assert (out / "geometry.png").is_file() and not (out / "geometry.png").is_symlink()
    assert os.path.exists("/dev/null") and not Path("/dev/null").is_file()


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_export_to_stdout_and_dev_null_still_streams(capfd):
    assert main(["export", "json", "--out", "/dev/stdout", "-q"]) == 0
    assert json.loads(capfd.readouterr().out)["schema_version"] == 1
    assert main(["export", "json", "--out", "/dev/null", "-q"]) == 0 and not Path("/dev/null").is_file()


def test_read_json_depth_limit_counts_brackets_outside_strings_only(tmp_path):
    p = tmp_path / "x.json"
    limit = io.runfiles.MAX_JSON_DEPTH
    p.write_text("[" * limit + "]" * limit)
    assert io.read_json(p) is not None
    p.write_text("[" * (limit + 1) + "]" * (limit + 1))
    with pytest.raises(ConfigError, match=f"nested more than {limit} levels"):
        io.read_json(p)
    p.write_text(json.dumps({"a": "[" * 1000 + '\\"{' * 100}))
    assert io.read_json(p)["a"].startswith("[[[")
