"""Run one quick study of ``tests/test_regression.py`` in a fresh process (also: record its baseline).

    python tests/regression_run.py NAME OUT_DIR           # writes OUT_DIR/summary.json
    python tests/regression_run.py NAME --record          # writes tests/data/regression/<machine>/NAME.json

A fresh interpreter per study, set up as every entry point sets up JAX (float64, the
one-thread XLA pool), so nothing another test did in the pytest process can change the
numbers.  ``<machine>`` is :func:`machine`: the baselines are per CPU model, because the
POF gain design amplifies the round-off differences between CPU models (docs/getting_started.md).
"""

import json
import platform
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
DATA = HERE / "data" / "regression"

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


def machine() -> str:
    """The CPU model as a directory name (``/proc/cpuinfo``'s model name, else ``platform.processor()``)."""
    name = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "unknown"


def run(name: str, out: Path) -> dict:
    from jaxplat.runtime import xla as xla_runtime

    xla_runtime.configure()
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxplat.app import config
    from jaxplat.app.studies import runner

    kind, sets = QUICK[name]
    # recorded with the Euler-Bernoulli model, the default of the time (Timoshenko now)
    cfg = config.apply_overrides(config.load_config(kind), [*sets, "design.beam_theory=euler_bernoulli"])
    runner(kind)(config.resolved_config(cfg), out, quiet=True)
    return json.loads((out / "summary.json").read_text())


if __name__ == "__main__":
    name, dest = sys.argv[1], sys.argv[2]
    if dest == "--record":
        with tempfile.TemporaryDirectory() as tmp:
            s = run(name, Path(tmp))
        path = DATA / machine() / f"{name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(s, indent=1) + "\n")
        print(path)
    else:
        run(name, Path(dest))
