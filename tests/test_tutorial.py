"""docs/your_own_hardware.md, run: its TOML files as the page writes them, and the output the
page shows (the modal table, the sweep's verdict line)."""

from pathlib import Path

import pytest

from jaxplat.app.cli import main

PAGE = Path(__file__).resolve().parents[1] / "docs" / "your_own_hardware.md"


def _blocks(lang):
    """The page's fenced blocks of language ``lang`` ("" for a plain fence), in order."""
    out, cur, kind = [], None, None
    for line in PAGE.read_text().splitlines():
        if line.startswith("```"):
            if cur is None:
                cur, kind = [], line[3:].strip()
            else:
                if kind == lang:
                    out.append("\n".join(cur) + "\n")
                cur = None
        elif cur is not None:
            cur.append(line)
    return out


@pytest.fixture()
def files(tmp_path):
    tomls = _blocks("toml")
    assert len(tomls) == 2 and 'name = "my_wheel"' in tomls[0] and 'kind = "controllers"' in tomls[1]
    (tmp_path / "my_wheel.toml").write_text(tomls[0])
    (tmp_path / "my_controllers.toml").write_text(tomls[1])
    return tmp_path


def test_the_modes_are_the_pages_table(files, capsys):
    assert main(["modal", "--config", str(files / "my_wheel.toml"), "--n-modes", "8"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    shown = next(b for b in _blocks("") if b.startswith("Modal analysis")).strip().splitlines()
    assert out == shown


def test_the_sweep_says_what_the_page_says(files, capsys):
    assert main(["run", str(files / "my_wheel.toml"), "--out", str(files / "runs" / "my_wheel")]) == 0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    shown = next(b for b in _blocks("") if "verdict: rwa:" in b).strip()
    assert last == shown
    for png in ("campbell.png", "waterfall_base_force.png", "sweep_rms.png"):
        assert (files / "runs" / "my_wheel" / png).stat().st_size > 1000


def test_the_controllers_file_is_a_valid_experiment(files):
    from jaxplat.app.config import get, load_config

    cfg = load_config(str(files / "my_controllers.toml"))
    assert get(cfg, "experiment.kind") == "controllers" and float(get(cfg, "design.rwa.mass")) == 4.0
