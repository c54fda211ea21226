"""Regenerate the figures shown in the docs from quick runs of the built-in studies.

    python docs/figures/make_figures.py            # writes docs/figures/*.png (a few minutes on 2 cores)

Every figure comes from ``jaxplat run`` / ``jaxplat plot`` with the settings below, so
the pictures in the docs are what the current code produces.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

RUNS = {
    "paper": (["run", "paper", "--set", "disturbance.duration=0.2"],
              {"frf_closed_vs_open.png": "paper_frf.png", "modes.png": "modes.png",
               "fig8_sensors.png": "paper_sensors.png"}),
    "rwa": (["run", "rwa", "--set", "rwa.n_rpm=201", "--set", "rwa.check_seconds=0"],
            {"campbell.png": "rwa_campbell.png", "waterfall.png": "rwa_waterfall.png",
             "sweep_rms.png": "rwa_sweep.png"}),
    "montecarlo": (["run", "montecarlo", "--samples", "64", "--set", "montecarlo.sim_samples=0",
                    "--set", "montecarlo.plant=design"],
                   {"hist_min_attenuation.png": "mc_min_attenuation.png",
                    "hist_frequencies.png": "mc_frequencies.png"}),
    "optimize": (["run", "optimize", "--set", "optimize.steps=60", "--set", "optimize.outer=2",
                  "--set", "optimize.gradient_check=false", "--set", "optimize.paper_reference=false",
                  "--set", "optimize.pareto=true", "--set", "optimize.pareto_steps=20"],
                 {"pareto.png": "optimize_pareto.png", "history.png": "optimize_history.png",
                  "geometry_before_after.png": "optimize_geometry.png"}),
}


def main(argv=None) -> int:
    from jaxplat.app.cli import main as cli

    only = set(argv or sys.argv[1:]) or set(RUNS)
    with tempfile.TemporaryDirectory() as tmp:
        for name, (args, files) in RUNS.items():
            if name not in only:
                continue
            out = Path(tmp) / name
            rc = cli([*args, "--out", str(out), "-q"])
            if rc != 0:
                print(f"make_figures: {name} failed (exit {rc})", file=sys.stderr)
                return rc
            for src, dst in files.items():
                shutil.copyfile(out / src, HERE / dst)
                print(f"wrote docs/figures/{dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
