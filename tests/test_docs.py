"""The documentation matches the tree: one generated module map, API pages, no stale references."""

import dataclasses
import importlib
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))
import module_map  # noqa: E402

PAGES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
#: Where the library cites itself: docstrings and comments, the built-in experiments.
SOURCES = sorted((ROOT / "jaxplat").rglob("*.py")) + sorted((ROOT / "jaxplat").rglob("*.toml"))


def test_the_module_map_is_generated_and_current():
    stale = [str(p.relative_to(ROOT)) for p, (old, new) in module_map.targets().items() if old != new]
    assert not stale, f"out of date (run python docs/module_map.py): {stale}"


def test_the_layers_name_every_module_once():
    import jaxplat

    assert module_map.layers() == jaxplat.LAYERS
    entries = [e for _t, _w, es in jaxplat.LAYERS for e in es]
    assert len(entries) == len(set(entries))
    covered = {m for e in entries for m in module_map.members(e, module_map.modules())}
    assert covered == set(module_map.modules()) - {"jaxplat"}


def test_every_module_has_an_api_page_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for name in module_map.modules():
        page = module_map.api_page(name)
        if page is None:
            continue
        text = (ROOT / "docs" / "api" / page).read_text()
        one_page = next((p for p in module_map.ONE_PAGE if name == p or name.startswith(p + ".")), None)
        assert f"::: {name}\n" in text + "\n" or (one_page and f"::: {one_page}" in text), (name, page)
        assert f"api/{page}" in nav, f"docs/api/{page} is not in mkdocs.yml's nav"
    for page in (ROOT / "docs" / "api").rglob("*.md"):
        assert f"api/{page.relative_to(ROOT / 'docs' / 'api').as_posix()}" in nav, page


#: A placeholder in a name or path (``jaxplat/app/experiments/NAME.toml``, ``studies.KIND``).
PLACEHOLDER = re.compile(r"(?:^|[./])(?:NAME|FILE|KIND)(?:[./]|$)")


def _dotted_names():
    for p in PAGES + SOURCES:
        text = p.read_text()
        for m in re.finditer(r"\bjaxplat(?:\.[A-Za-z_]\w*)+", text):
            if not PLACEHOLDER.search(m.group(0)):
                yield p, m.group(0).rstrip(".")
        for m in re.finditer(r"^\s*from (jaxplat(?:\.\w+)*) import ([\w, ]+)", text, re.M):  # code examples
            for name in m.group(2).split(","):
                if name.strip():
                    yield p, f"{m.group(1)}.{name.split(' as ')[0].strip()}"


def _resolve(name: str):
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        mod = ".".join(parts[:k])
        try:
            obj = importlib.import_module(mod)
        except ModuleNotFoundError:
            continue
        for attr in parts[k:]:
            if hasattr(obj, attr):
                obj = getattr(obj, attr)
            elif dataclasses.is_dataclass(obj) and attr in {f.name for f in dataclasses.fields(obj)}:
                return True
            elif attr in getattr(obj, "__annotations__", {}):
                return True
            else:
                return False
        return True
    return False  # no alias layer: a name resolves at its current path or not at all


def test_every_dotted_name_in_the_docs_and_the_sources_resolves():
    missing = sorted({f"{p.relative_to(ROOT)}: {n}" for p, n in _dotted_names() if not _resolve(n)})
    assert not missing, missing


def test_every_path_in_the_docs_exists_and_no_line_number_citations():
    bad = []
    for p in PAGES:
        text = p.read_text()
        for m in re.finditer(r"\b(jaxplat|tests|benchmarks|experiments|docs)/[\w./*-]*\w", text):
            path = m.group(0)
            if PLACEHOLDER.search(path) or "*" in path:
                continue
            if not (ROOT / path).exists():
                bad.append(f"{p.relative_to(ROOT)}: {path}")
        bad += [f"{p.relative_to(ROOT)}: {m.group(0)} (a line number drifts: name the function)"
                for m in re.finditer(r"\b[\w/]+\.py:\d+", text)]
    assert not bad, bad


@pytest.mark.parametrize("page", ["robust.md", "performance.md"])
def test_reference_pages_hold_no_dated_run_logs(page):
    text = (ROOT / "docs" / page).read_text()
    assert "/tmp/" not in text
    assert not re.search(r"(?m)^#+ .*(Run \d|run of 20\d\d)", text), "dated runs belong in docs/results/"
    assert f"results/{page}" in text
