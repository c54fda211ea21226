"""Experiment configuration: schema, error messages, overrides, resolution, provenance."""

import json
import re

import numpy as np
import pytest

from jaxplat.app.config import (
    ConfigError,
    apply_overrides,
    design_from_config,
    load_config,
    parse_config,
    parse_override,
    resolved_config,
    run_metadata,
    validate_config,
)
from jaxplat.design import paper_design


def _write(tmp_path, text, name="exp.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _err_file(tmp_path, text, name="exp.toml"):
    p = _write(tmp_path, text, name)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "\n" not in msg, msg
    assert msg.startswith(str(p) + ": "), msg
    return msg


# --------------------------------------------------------------------------- bad inputs
BAD_FILES = [
    # (toml text, substrings the one-line message must contain)
    ("[design.piezo]\nthicknes = 0.001\n",
     ["unknown key 'design.piezo.thicknes'", "did you mean 'design.piezo.thickness'"]),
    ("[controller]\ntau = \"fast\"\n", ["controller.tau", '"fast"', '"auto"']),
    ("[controller]\nN = 0\n", ["controller.N", "= 0", ">= 1"]),
    ("[controller]\nN = 2.5\n", ["controller.N", "2.5", "integer"]),
    ("[design.piezo]\nthickness = -0.001\n", ["design.piezo.thickness", "-0.001", "> 0"]),
    ("[design.piezo]\nstart = 1.5\n", ["design.piezo.start", "1.5", "<= 1"]),
    ("[design.aluminium]\nE = nan\n", ["design.aluminium.E", "nan", "finite"]),
    ("[disturbance]\nrms = inf\n", ["disturbance.rms", "inf", "finite"]),
    ("[design.geometry]\nvertical_lengths = [0.01, 0.005, 0.01, 0.02]\n",
     ["design.geometry.vertical_lengths", "wrong shape (4,)", "(4, 3)"]),
    ("[design.geometry]\nvertical_lengths = [[0.01, 0.005], [0.01]]\n",
     ["design.geometry.vertical_lengths", "ragged"]),
    ("[design.rwa]\ninertia = [0.04, \"x\", 0.08]\n", ["design.rwa.inertia", "str"]),
    ("[output]\nplots = 1\n", ["output.plots", "true or false"]),
    ("[experiment]\nkind = \"papr\"\n", ["experiment.kind", '"papr"', '"paper"']),
    ("[experiment]\nseed = -1\n", ["experiment.seed", "-1", ">= 0"]),
    ("[controller]\nQ = 0\n", ["controller.Q", "> 0"]),
    ("[design]\npiezo = 3\n", ["design.piezo", "section"]),
    ("[controller.tau]\nvalue = 1\n", ["controller.tau", "table"]),
    ("[desing]\nn_sub = 1\n", ["unknown key 'desing'", "did you mean 'design'"]),
    ("[design]\nvertical_lengths = 0.01\n",
     ["unknown key 'design.vertical_lengths'", "did you mean 'design.geometry.vertical_lengths'"]),
    ("[design]\nn_sub = 0\n", ["design.n_sub", ">= 1"]),
    ("[design.piezo]\nstart = 0.6\nextent = 0.6\n", ["design.piezo.start + design.piezo.extent", "1.2", "<= 1"]),
    ("[output]\ndpi = true\n", ["output.dpi", "integer"]),
]


@pytest.mark.parametrize("text,parts", BAD_FILES, ids=[t[0].split("\n")[1][:24] for t in BAD_FILES])
def test_bad_config_file(tmp_path, text, parts):
    msg = _err_file(tmp_path, text)
    for s in parts:
        assert s in msg, f"{s!r} not in {msg!r}"


def test_not_toml_names_file_and_parser_message(tmp_path):
    msg = _err_file(tmp_path, "[design\nn_sub = 1\n", "broken.toml")
    assert "broken.toml" in msg and "not a valid TOML file" in msg
    assert "line 1" in msg  # tomllib's location


def test_binary_file_is_not_toml(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="bin.toml: not a valid TOML file"):
        load_config(p)


def test_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and "no such file" in str(e.value)
    with pytest.raises(ConfigError, match="not a built-in experiment"):
        load_config("no_such_experiment")


def test_directory_is_not_a_config(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_builtin_unknown_key_message_names_packaged_file():
    cfg = load_config("paper")
    cfg["design"]["piezo"]["thicknes"] = 0.001
    with pytest.raises(ConfigError) as e:
        validate_config(cfg, "paper.toml")
    assert str(e.value) == ("paper.toml: unknown key 'design.piezo.thicknes' "
                            "(did you mean 'design.piezo.thickness'?)")


BAD_SETS = [
    ("design.piezo.thickness", ["expected KEY=VALUE"]),
    ("=0.1", ["bad key"]),
    ("design.piezo.thickness=", ["missing value"]),
    ("design.piezo.thickness=[0.1, 0.2", ["not a TOML value"]),
    ("design.piezo.thicknes=0.001", ["unknown key 'design.piezo.thicknes'", "design.piezo.thickness"]),
    ("controller.tau=fast", ["controller.tau", '"fast"']),
    ("controller.N=0", ["controller.N", ">= 1"]),
    ("design.piezo.thickness=-1e-3", ["design.piezo.thickness", "-0.001", "> 0"]),
    ("design.piezo=1", ["section"]),
    ("design.piezo.start=nan", ["design.piezo.start", "finite"]),
]


@pytest.mark.parametrize("text,parts", BAD_SETS, ids=[t[0] for t in BAD_SETS])
def test_bad_override(text, parts):
    with pytest.raises(ConfigError) as e:
        apply_overrides({}, [text])
    msg = str(e.value)
    assert msg.startswith("--set"), msg
    assert "\n" not in msg
    for s in parts:
        assert s in msg, f"{s!r} not in {msg!r}"


# --------------------------------------------------------------------------- good inputs
def test_builtin_configs_load_and_resolve():
    for name in ("paper", "optimize", "montecarlo", "rwa"):
        cfg = load_config(name)
        assert cfg["experiment"]["kind"] == name
        r = resolved_config(cfg)
        # the base sections and the experiment's own section, nothing else
        own = {name} - {"paper"}
        assert set(r) == {"experiment", "design", "controller", "disturbance", "launch", "output"} | own
        json.dumps(r)  # serialisable
    r = resolved_config(load_config("paper"))
    c = r["controller"]
    assert (c["Q"], c["R"], c["tau"], c["N"], c["n_modes"]) == (1e12, 0.5, "auto", "auto", 6)
    d = r["disturbance"]
    assert (d["rms"], d["f_max"], d["duration"], d["seed"]) == (1.0, 1000.0, 1.0, 0)
    assert np.shape(r["design"]["geometry"]["vertical_lengths"]) == (4, 3)
    assert np.shape(r["design"]["sections"]["width"]) == (20,)


def test_paper_toml_is_the_paper_design():
    from conftest import assert_trees_allclose

    assert_trees_allclose(design_from_config(load_config("paper")), paper_design(), rtol=1e-15)


def test_resolved_config_round_trips(tmp_path):
    cfg = apply_overrides(load_config("paper"), ["design.piezo.thickness=0.0012"])
    r = resolved_config(cfg)
    p = tmp_path / "config.json"
    p.write_text(json.dumps(r))
    again = load_config(p)
    assert resolved_config(again) == r


def test_set_changes_exactly_that_leaf():
    import jax

    base = design_from_config(load_config("paper"))
    new = design_from_config(apply_overrides(load_config("paper"), ["design.piezo.thickness=0.0012"]))
    np.testing.assert_array_equal(np.asarray(new.piezo.thickness), np.full(8, 0.0012))
    flat_a = jax.tree_util.tree_flatten_with_path(base)[0]
    flat_b = jax.tree_util.tree_flatten_with_path(new)[0]
    changed = [jax.tree_util.keystr(pa) for (pa, a), (_, b) in zip(flat_a, flat_b, strict=True)
               if not np.array_equal(np.asarray(a), np.asarray(b))]
    assert changed == [".piezo.thickness"]
    assert new.n_sub == base.n_sub and new.piezo.beams == base.piezo.beams


def test_broadcasting_rules():
    cfg = apply_overrides({}, ["design.geometry.vertical_lengths=[0.012, 0.005, 0.014]",
                               "design.geometry.radius=0.05",
                               "design.piezo.start=[0, 0.1, 0, 0, 0, 0, 0, 0.2]",
                               "design.piezo.extent=0.5"])
    d = design_from_config(cfg)
    np.testing.assert_array_equal(np.asarray(d.geometry.vertical_lengths), np.tile([0.012, 0.005, 0.014], (4, 1)))
    np.testing.assert_array_equal(np.asarray(d.geometry.radius), np.full(4, 0.05))
    assert float(d.piezo.start[1]) == 0.1 and float(d.piezo.start[7]) == 0.2
    full = [[0.01, 0.005, 0.01]] * 3 + [[0.011, 0.005, 0.012]]
    d = design_from_config({"design": {"geometry": {"vertical_lengths": full}}})
    np.testing.assert_array_equal(np.asarray(d.geometry.vertical_lengths), np.asarray(full))


def test_override_values_are_toml_and_bare_words_are_strings():
    assert parse_override("controller.tau=auto") == ("controller.tau", "auto")
    assert parse_override("experiment.name=my-run") == ("experiment.name", "my-run")
    assert parse_override('experiment.name="a b"') == ("experiment.name", "a b")
    assert parse_override("controller.N = 8") == ("controller.N", 8)
    assert parse_override("output.plots=false") == ("output.plots", False)
    assert parse_override("design.rwa.inertia=[0.04, 0.04, 0.1]") == ("design.rwa.inertia", [0.04, 0.04, 0.1])
    cfg = apply_overrides({}, ["controller.tau=0.002", "controller.N=5", "design.n_sub=2"])
    assert cfg == {"controller": {"tau": 0.002, "N": 5}, "design": {"n_sub": 2}}


def test_apply_overrides_does_not_mutate():
    cfg = load_config("paper")
    before = json.dumps(cfg, sort_keys=True)
    apply_overrides(cfg, ["design.piezo.thickness=0.002"])
    assert json.dumps(cfg, sort_keys=True) == before


def test_schema_is_a_value_per_kind():
    """What a configuration accepts depends on its kind only, not on what was imported."""
    from jaxplat.app.config import schema_for

    with pytest.raises(ConfigError, match="'optimize'.*experiment kind 'optimize'"):
        validate_config({"optimize": {"steps": 3}}, "x.toml")
    assert validate_config({"experiment": {"kind": "optimize"}, "optimize": {"steps": 3}})
    with pytest.raises(ConfigError, match="montecarlo.samples"):
        apply_overrides(load_config("paper"), ["montecarlo.samples=4"])
    s1, s2 = schema_for("optimize"), schema_for("optimize")
    s1["optimize.new_key"] = None  # a copy: mutating it changes nothing
    assert "optimize.new_key" not in s2


def test_old_and_new_spelling_together_must_agree(tmp_path):
    msg = _err_file(tmp_path, '[experiment]\nkind = "optimize"\n[controller]\nvoltage_limit = 40.0\n'
                              '[optimize]\nvoltage_limit = 30.0\n')
    assert "voltage_limit" in msg


def test_integer_keys_have_an_upper_bound(tmp_path):
    with pytest.raises(ConfigError, match="disturbance.seed"):
        apply_overrides(load_config("paper"), ["disturbance.seed=99999999999999999999"])
    with pytest.raises(ConfigError, match="montecarlo.samples"):
        apply_overrides(load_config("montecarlo"), ["montecarlo.samples=1000000000000"])


def test_run_metadata(monkeypatch):
    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")
    m = run_metadata()
    for k in ("jax", "jaxlib", "numpy", "scipy", "optax", "matplotlib", "jaxplat"):
        assert k in m["packages"]
    assert m["packages"]["numpy"] == np.__version__
    assert m["git_revision"] is None
    assert m["python"] and m["platform"] and m["timestamp"]
    json.dumps(m)


WHEEL_TOML = """
[experiment]
kind = "rwa"
[rwa]
wheel = "harmonics"
[rwa.harmonics]
ratio = [1.0, 2.5]
radial_force_n = [0.5, 0.1]
axial_force_n = 0.2
reference_rpm = 3000.0
"""


def test_wheel_harmonics_from_toml_resolve_and_bad_tables_get_one_line():
    cfg = parse_config(WHEEL_TOML, "wheel.toml")
    r = resolved_config(cfg)["rwa"]["harmonics"]
    assert r["ratio"] == [1.0, 2.5] and r["radial_force_n"] == [0.5, 0.1]
    assert r["axial_force_n"] == [0.2] and r["radial_torque_nm"] == [0.0]  # a number is a list of one
    bad = {
        "rwa.harmonics.radial_force_n=[1, 2, 3]": "radial_force_n has 3 entries and rwa.harmonics.ratio 2",
        "rwa.harmonics.ratio=[0, 1]": "rwa.harmonics.ratio = [0, 1]: must be > 0 (entry 0)",
        "rwa.harmonics.ratio=[]": "rwa.harmonics.ratio = []: give at least one",
        "rwa.harmonics.radial_force_n=[[1, 2]]": "flat, not nested",
        "rwa.harmonics.radial_force_n=[1, \"x\"]": "found str",
    }
    for override, msg in bad.items():
        with pytest.raises(ConfigError, match=re.escape(msg)):
            apply_overrides(cfg, [override])
    with pytest.raises(ConfigError, match="every amplitude zero: the wheel exerts no force"):
        apply_overrides(cfg, ["rwa.harmonics.radial_force_n=0", "rwa.harmonics.axial_force_n=0"])
