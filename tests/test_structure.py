"""The package's structure: one way down, no private names across modules, schema as a value."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "jaxplat"
#: Layers on top of the numerical core: the core imports none of them.
TOP = ("jaxplat.studies", "jaxplat.cli", "jaxplat.io", "jaxplat.plot", "jaxplat.config", "jaxplat.__main__",
       "jaxplat.rundir")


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
    assert "jaxplat.statespace" in core and "jaxplat.optim.solver" in core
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
                                                        "linalg", "pof", "discrete", "statespace", "runtime",
                                                        "batching", "paper", "design", "frame", "piezo"}:
                    offenders.append(f"{name}: {v.id}.{node.attr}")
    assert not offenders, offenders


def test_no_module_over_about_600_lines():
    long = {n: len(p.read_text().splitlines()) for n, p in _modules().items()}
    assert all(v <= 650 for v in long.values()), {n: v for n, v in long.items() if v > 650}


def test_no_process_exit_or_global_settings_in_the_library():
    for name, path in _modules().items():
        # entry-point modules: the CLI, and the helpers only it enters (runtime's watchdog,
        # interrupts' bounded join)
        if name in ("jaxplat.runtime", "jaxplat.cli", "jaxplat.__main__", "jaxplat.interrupts"):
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

    from jaxplat import batching, optim, scatter, statespace
    from jaxplat.studies import fields

    assert fields.STRATEGIES == batching.STRATEGIES
    assert set(fields.PARETO_BATCHING) == set(optim.PARETO_BATCHING)
    assert fields.EIGENSOLVERS == statespace.EIGENSOLVERS
    assert {f.name: f.default for f in dataclasses.fields(scatter.Scatter)} == \
        {k: v[0] for k, v in fields.SCATTER_DEFAULTS.items()}


_FRESH = """
import json, sys
import jaxplat.config as c
out = {}
for kind in ("paper", "optimize", "montecarlo", "rwa"):
    r = c.resolved_config(c.load_config(kind))
    out[kind] = sorted(r)
out["modules"] = sorted(m for m in sys.modules if m.startswith("jaxplat"))
print(json.dumps(out))
"""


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
    assert not [m for m in out["modules"] if m.startswith(("jaxplat.optim", "jaxplat.plot", "jaxplat.studies."))
                and m != "jaxplat.studies.fields"], out["modules"]
