"""The four studies give the numbers they gave before the restructuring (issue: one way down).

``tests/data/regression/*.json`` are the ``summary.json`` files of the quick runs below.
They were first recorded with the code before the restructuring (commit 0a24f0c), and the
restructured tree reproduced them (commit 423b584): paper and rwa bit-identical, the Monte
Carlo to 2.9e-13 relative, the optimiser to 1.8e-9 (6.6e-11 dB on a 0.036 dB value).
Later, intended numerical changes (the O(n^3) doubling Lyapunov solver, the one-thread XLA
pool) perturb round-off, which the POF gain design amplifies on its flat optimum: the
paper POF attenuation moved by 1e-5 relative, the Monte Carlo quantiles by 3e-5, the
ill-conditioned spillover-aware redesign by up to 8 %.  The files were then re-recorded
with the submitted code, so the test guards every later change at 1e-9.  Every number is
compared with ``rtol = 1e-9`` and ``atol = 1e-9`` (the absolute floor only matters for
quantities near zero); timings are not compared.

Measured 2026-12-17 on a new machine (AMD EPYC, 2 cores): the paper, rwa and Monte Carlo
cases fail against these files by up to 3e-4 relative in POF-derived values (RWA
closed-loop base force), and the code of commit 35354b6 (the one that recorded them) fails
identically there, giving the same numbers as the code of this session; two runs of the
rwa case in different processes on that machine also differed by 3e-4 (3.10992e-5 vs
3.10812e-5 N).  The POF gain design amplifies round-off differences between machines and
processes beyond 1e-9, so these cases are not reproducible at this tolerance across
machines: re-recording them would not help.  Still open (issue 11's notes).
"""

import json
import math
from pathlib import Path

import pytest

from jaxplat import config
from jaxplat.studies import runner

DATA = Path(__file__).resolve().parent / "data" / "regression"

QUICK = {
    "paper": ("paper", ["disturbance.duration=0.2", "output.plots=false"]),
    "optimize": ("optimize", ["optimize.steps=12", "optimize.outer=2", "optimize.gradient_check=false",
                              "optimize.paper_reference=false", "output.plots=false"]),
    "rwa": ("rwa", ["output.plots=false"]),
    # recorded with the lax.map default of the time; vmap (the default now) agrees to round-off
    # but the summary records the strategy, so the comparison pins it; recorded on the 6-mode
    # design model, the default of the time (the evaluation plant now)
    "mc": ("montecarlo", ["montecarlo.samples=16", "output.plots=false", "montecarlo.strategy=map",
                          "montecarlo.plant=design"]),
}
SKIP = ("wall_time", "timing", "throughput", "seconds", "_s", "design_time", "compile")


def compare(a, b, path, out):
    if any(k in path.rsplit("/", 1)[-1] for k in SKIP) or "/timing" in path or "timings" in path:
        return
    if isinstance(a, dict):
        assert isinstance(b, dict), path
        assert set(a) <= set(b), (path, set(a) - set(b))  # new entries may be added, none lost
        for k in a:
            compare(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            compare(x, y, f"{path}[{i}]", out)
    elif a is None:
        assert b is None, (path, a, b)  # an undefined value stays undefined
    elif isinstance(a, float) or isinstance(b, float):
        if not math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9):
            out.append((path, a, b))
    else:
        assert a == b, (path, a, b)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(QUICK))
def test_study_reproduces_the_numbers_from_before_the_restructuring(name, tmp_path):
    kind, sets = QUICK[name]
    # recorded with the Euler-Bernoulli model, the default of the time (Timoshenko now)
    cfg = config.apply_overrides(config.load_config(kind), [*sets, "design.beam_theory=euler_bernoulli"])
    s = runner(kind)(config.resolved_config(cfg), tmp_path, quiet=True)
    got = json.loads((tmp_path / "summary.json").read_text())
    ref = json.loads((DATA / f"{name}.json").read_text())
    bad = []
    compare(ref, got, name, bad)
    assert not bad, bad[:10]
    assert isinstance(s, dict)
