"""The package's structure: layers one way down, no private names across modules, schema as a value."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import jaxplat

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "jaxplat"
#: Layers on top of the numerical core: the core imports none of them.
TOP = ("jaxplat.app", "jaxplat.io", "jaxplat.plot", "jaxplat.__main__")

#: The layers, lowest first (jaxplat.LAYERS, the one table: docs/module_map.py renders it):
#: a module imports only modules of its own layer or a lower one.
LAYERS = tuple(tuple(f"jaxplat.{e}" for e in entries) for _name, _what, entries in jaxplat.LAYERS)
#: At most this many modules directly in jaxplat/ (the rest live in the layer packages).
MAX_ROOT_MODULES = 15


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules():
    return {_module_name(p): p for p in PKG.rglob("*.py")}


def _imports(name: str, path: Path):
    """Every jaxplat module ``name`` imports (module level and inside functions), resolved."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.startswith("jaxplat")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("jaxplat"):
                continue
            out.append(mod)
            for a in node.names:  # "from . import io" imports a module
                if f"{mod}.{a.name}" in _modules():
                    out.append(f"{mod}.{a.name}")
    return out


def _graph():
    mods = _modules()
    g = {}
    for name, path in mods.items():
        deps = set()
        for m in _imports(name, path):
            while m not in mods and "." in m:
                m = m.rsplit(".", 1)[0]
            if m in mods and m != name and m != "jaxplat":
                deps.add(m)
        g[name] = deps
    return g


def test_import_graph_has_no_cycle():
    g = _graph()
    state = {}
    stack = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for d in sorted(g[n]):
            if state.get(d) == 1:
                cyc = stack[stack.index(d):] + [d]
                pytest.fail("import cycle: " + " -> ".join(cyc))
            if d not in state:
                visit(d)
        stack.pop()
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n)


def test_core_imports_no_studies_cli_io_plot():
    g = _graph()
    core = [n for n in g if not any(n == t or n.startswith(t + ".") for t in TOP)]
    assert "jaxplat.plant.statespace" in core and "jaxplat.optim.solver" in core
    for n in core:
        bad = [d for d in g[n] if any(d == t or d.startswith(t + ".") for t in TOP)]
        assert not bad, f"{n} imports {bad}"


def test_no_private_names_across_modules():
    mods = _modules()
    offenders = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("jaxplat")):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        offenders.append(f"{name}: from {node.module} import {a.name}")
            elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                v = node.value
                if isinstance(v, ast.Name) and v.id in {"io", "plot", "config", "cfgmod", "mc", "opt", "modal",
                                                        "linalg", "pof", "discrete", "sampling", "statespace", "runtime",
                                                        "batching", "paper", "design", "frame", "piezo", "process",
                                                        "xla", "loop", "controllers", "compensator"}:
                    offenders.append(f"{name}: {v.id}.{node.attr}")
    assert not offenders, offenders


def _layer(name: str) -> int:
    for i, layer in enumerate(LAYERS):
        if any(name == p or name.startswith(p + ".") for p in layer):
            return i
    raise AssertionError(f"{name} is in no layer of tests/test_structure.py LAYERS")


def test_every_module_imports_only_its_own_layer_or_lower():
    g = _graph()
    bad = [f"{n} (layer {_layer(n)}) imports {d} (layer {_layer(d)})"
           for n in sorted(g) if n != "jaxplat" for d in sorted(g[n]) if _layer(d) > _layer(n)]
    assert not bad, bad


@pytest.mark.parametrize("package, forbidden", [
    ("jaxplat.kernels", ("jaxplat.structure", "jaxplat.plant", "jaxplat.control", "jaxplat.design")),
    ("jaxplat.runtime", ("jaxplat.structure", "jaxplat.plant", "jaxplat.control", "jaxplat.design")),
    ("jaxplat.structure", ("jaxplat.plant", "jaxplat.control")),
    ("jaxplat.plant", ("jaxplat.control",)),
    ("jaxplat.control", ("jaxplat.optim", "jaxplat.paper", "jaxplat.realistic", "jaxplat.montecarlo",
                         "jaxplat.rwa")),
    ("jaxplat", ("jaxplat.app",)),  # nothing below app imports app
])
def test_package_rules(package, forbidden):
    g = _graph()
    inside = [n for n in g if (n == package or n.startswith(package + "."))
              and not (package == "jaxplat" and (n.startswith("jaxplat.app") or n == "jaxplat.__main__"))]
    assert inside
    bad = [f"{n} imports {d}" for n in inside for d in g[n]
           if any(d == f or d.startswith(f + ".") for f in forbidden)]
    assert not bad, bad


def test_at_most_15_modules_at_the_package_root():
    root = sorted(p.name for p in PKG.glob("*.py"))
    assert len(root) <= MAX_ROOT_MODULES, root
    assert set(p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()) == {
        "kernels", "runtime", "structure", "plant", "control", "optim", "io", "plot", "app"}


#: The flat module paths from before the layered packages (removed, with no alias).
_REMOVED_PATHS = ("linalg", "subspace", "numerics", "frame", "constraints", "modal", "piezo", "clearance",
                  "statespace", "evalplant", "disturbance", "scatter", "discrete", "compensator", "controllers",
                  "pof", "lqr", "loop", "response", "xla_runtime", "batching", "distributed", "provenance",
                  "atomic", "cli", "config", "schema", "rundir", "studies")

_LEGACY = """
import importlib, json, sys
import jaxplat
out = {"after_import": sorted(m for m in sys.modules if m.startswith("jaxplat")), "imports": []}
for leaf in %r:
    try:
        importlib.import_module("jaxplat." + leaf)
        out["imports"].append(leaf)
    except ModuleNotFoundError:
        pass
print(json.dumps(out))
""" % (_REMOVED_PATHS,)


def test_removed_module_paths_do_not_import_and_import_jaxplat_stays_cheap():
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", _LEGACY], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["after_import"] == ["jaxplat"], out["after_import"]  # "import jaxplat" stays cheap
    assert out["imports"] == [], out["imports"]  # no silent alias
    for leaf in _REMOVED_PATHS:
        assert not (PKG / f"{leaf}.py").exists() and not (PKG / leaf).exists(), f"jaxplat.{leaf} is a file"


def test_built_in_experiments_are_package_data():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    text = (ROOT / "pyproject.toml").read_text()
    data = tomllib.loads(text)
    assert data["project"]["scripts"]["jaxplat"] == "jaxplat.__main__:main"  # signals handled before JAX loads
    assert data["tool"]["setuptools"]["package-data"] == {"jaxplat.app": ["experiments/*.toml"]}
    assert sorted(p.stem for p in (PKG / "app" / "experiments").glob("*.toml")) == sorted(
        ("paper", "optimize", "montecarlo", "rwa", "controllers", "robust"))


def _is_exception_class(node) -> bool:
    names = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
    return any(n.endswith(("Error", "Exception")) or n == "BaseException" for n in names)


def test_every_exception_class_is_defined_in_errors():
    import jaxplat.control.loop
    import jaxplat.errors as errors
    import jaxplat.kernels.linalg
    import jaxplat.runtime.xla

    where = {n: [c.name for c in ast.parse(p.read_text()).body if isinstance(c, ast.ClassDef)
                 and _is_exception_class(c)] for n, p in _modules().items()}
    assert {n: c for n, c in where.items() if c and n != "jaxplat.errors"} == {}
    assert set(where["jaxplat.errors"]) == set(errors.__all__)
    # the one SamplingError, a ConfigError (exit status 2)
    assert issubclass(errors.SamplingError, errors.ConfigError)
    assert jaxplat.kernels.linalg.LyapunovInputError is errors.LyapunovInputError
    assert jaxplat.runtime.xla.XlaRuntimeError is errors.XlaRuntimeError


def test_no_bare_value_error_is_raised_in_the_library():
    """A user reaches the library through typed errors (ConfigError, DesignError, ...: one line and
    exit 2 on the command line), never a bare ValueError; the schema's own consistency check is
    a programming error of the package."""
    bare = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and \
                    isinstance(node.exc.func, ast.Name) and node.exc.func.id == "ValueError":
                bare.append(f"{name}:{node.lineno}")
    assert [b for b in bare if not b.startswith("jaxplat.app.schema:")] == [], bare


def test_no_module_over_about_600_lines():
    long = {n: len(p.read_text().splitlines()) for n, p in _modules().items()}
    assert all(v <= 650 for v in long.values()), {n: v for n, v in long.items() if v > 650}


def test_no_process_exit_or_global_settings_in_the_library():
    for name, path in _modules().items():
        # entry-point modules: the CLI, and the helpers only it enters (interrupts' bounded join)
        if name in ("jaxplat.runtime.process", "jaxplat.app.cli", "jaxplat.__main__", "jaxplat.app.interrupts"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            f = node.func
            owner = f.value.id if isinstance(f.value, ast.Name) else getattr(f.value, "attr", "")
            assert not (owner == "os" and f.attr == "_exit"), name
            assert not (owner == "sys" and f.attr == "exit"), name
            first = node.args[0] if node.args else None
            assert not (f.attr == "update" and isinstance(first, ast.Constant) and first.value == "jax_enable_x64"), name


def test_no_dangling_references_to_files_outside_the_repo():
    for name, path in _modules().items():
        text = path.read_text()
        for ref in ("DESIGN.md", "REFERENCES.md", "Issue 4", "issue 4"):
            assert ref not in text, f"{name} cites {ref}"


def test_fields_choices_match_the_library():
    import dataclasses

    from jaxplat import optim
    from jaxplat.app.studies import fields
    from jaxplat.plant import scatter, statespace
    from jaxplat.runtime import batching

    assert fields.STRATEGIES == batching.STRATEGIES
    assert set(fields.PARETO_BATCHING) == set(optim.PARETO_BATCHING)
    assert fields.EIGENSOLVERS == statespace.EIGENSOLVERS
    assert {f.name: f.default for f in dataclasses.fields(scatter.Scatter)} == \
        {k: v[0] for k, v in fields.SCATTER_DEFAULTS.items()}


_FRESH = """
import json, sys
import jaxplat.app.config as c
out = {}
for kind in ("paper", "optimize", "montecarlo", "rwa"):
    r = c.resolved_config(c.load_config(kind))
    out[kind] = sorted(r)
out["modules"] = sorted(m for m in sys.modules if m.startswith("jaxplat"))
print(json.dumps(out))
"""


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_configs_load_in_a_fresh_interpreter_that_imported_only_config():
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", _FRESH], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    base = ["controller", "design", "disturbance", "experiment", "output"]
    assert out["paper"] == base
    assert out["optimize"] == sorted(base + ["optimize"])
    assert out["montecarlo"] == sorted(base + ["montecarlo"])
    assert out["rwa"] == sorted(base + ["rwa"])
    # reading a configuration pulls in no study, optimiser or plotting code
    assert not [m for m in out["modules"] if m.startswith(("jaxplat.optim", "jaxplat.plot", "jaxplat.app.studies."))
                and m != "jaxplat.app.studies.fields"], out["modules"]
