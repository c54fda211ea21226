"""The authority a robust run leaves its controller: base force against voltage.

    python experiments/robust_h2_authority.py RUN [OUT.png]

For the start (the paper geometry of the run's layout) and the optimised design of a
finished ``jaxplat run robust --out RUN``: the full-state LQR bound of each nominal
platform's plant with every mode at 3-sigma voltages from 2 to 50 V
(:func:`jaxplat.control.synthesis.lqr_bound`), and the run's own controller on each
(``summary.json`` ``authority``).  Prints the table and draws the figure
(docs/figures/robust_h2_authority.png).
"""

import dataclasses
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxplat.runtime import xla  # noqa: E402

xla.configure()

from jaxplat.app.studies.robust import load_run  # noqa: E402
from jaxplat.control.synthesis import lqr_bound  # noqa: E402
from jaxplat.optim import init_params  # noqa: E402
from jaxplat.optim.params import design_of  # noqa: E402
from jaxplat.realistic import realistic_plant  # noqa: E402

VOLTS = (2.0, 4.0, 8.0, 15.0, 30.0, 50.0)


def main(run, out_png=None):
    prob, _lim, design, theta = load_run(run)
    s = json.loads((Path(run) / "summary.json").read_text())
    lp = dataclasses.replace(prob.loop, n_modes=prob.loop.n_all, squarings=prob.squarings_full)
    start = design_of(init_params(prob.base, theta, split=True, gain_scale=1.0), prob.base)
    curves = {}
    for name, d in (("start", start), ("optimised", design)):
        ev = realistic_plant(d, lp).ev
        curves[name] = [lqr_bound(ev, lp.W, lp.f_band, v) for v in VOLTS]
        for v, b in zip(VOLTS, curves[name], strict=True):
            print(f"{name:10s} {v:5.1f} V: LQR bound base {b['base_force_attenuation_db']:6.2f} dB, "
                  f"RWA {b['rwa_attenuation_db']:6.2f} dB (at {b['voltage_3sigma_v']:.2f} V)")
    pts = {k: s["authority"][k] for k in ("initial", "final")}
    for k, a in pts.items():
        print(f"controller {k}: base {a.get('base_force_attenuation_db')} dB at {a.get('voltage_3sigma_v')} V, "
              f"gain margin {a['gain_margin']}")
    if out_png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for (name, c), col in zip(curves.items(), ("tab:gray", "tab:blue"), strict=True):
            ax.plot([b["voltage_3sigma_v"] for b in c], [b["base_force_attenuation_db"] for b in c], "-o", color=col,
                    label=f"full-state LQR bound, {name} design")
        for (_k, a), col, lab in zip(pts.items(), ("tab:gray", "tab:blue"),
                                    ("H2 at the start (paper geometry, infeasible)", "co-designed H2 (feasible)"),
                                    strict=True):
            if a.get("voltage_3sigma_v") is not None:
                ax.plot(a["voltage_3sigma_v"], a["base_force_attenuation_db"], "*", ms=14, color=col,
                        label=f"{lab}, gain margin {a['gain_margin']:.2f}")
        ax.set_xscale("log")
        ax.set_xlabel("worst 3-sigma actuator voltage (V)")
        ax.set_ylabel("worst-axis base-force attenuation (dB, own open loop)")
        ax.set_title("Every mode, nominal platform: controller vs the physical bound")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_png, dpi=130)
        print("wrote", out_png)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)
