"""Multi-model H2 refinement of the reduced robust H2 compensator (docs/synthesis.md).

Starts from the robust LQG of the default `jaxplat run controllers` (the weights given on
the command line), reduced to K states by balanced truncation, and refines its matrices by
gradient (jaxplat.control.controllers.design_dynamic) on the sum of the H2 costs of four
models of the evaluation plant: 1x, 0.5x and 2x gains, and 1x with one extra fast step of
delay.  Every accepted step keeps all four loops stable, so the margins are kept by
construction while the nominal cost falls.  Prints base-force / RWA attenuation, voltage and
margins before and after.

    python experiments/synthesis_refine.py [--order 40] [--steps 20] [--r 3e-3] [--model-weight 0.3]
"""

import argparse
import dataclasses
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxplat.app import config as cfgmod  # noqa: E402
from jaxplat.app.studies.common import problem_from_config  # noqa: E402
from jaxplat.control.compensator import delay_compensator  # noqa: E402
from jaxplat.control.controllers import design_dynamic, dvf_compensator  # noqa: E402
from jaxplat.control.loop import loop_response, sample_fast  # noqa: E402
from jaxplat.control.synthesis import (  # noqa: E402
    MARGIN_SCALES,
    H2Weights,
    balanced_truncation,
    gain_margin_of,
    lqg_compensator,
    margins,
    z_weights,
)
from jaxplat.plant.evalplant import evaluation_plant, realistic_design  # noqa: E402
from jaxplat.plant.statespace import reduced_plant  # noqa: E402


def report(tag, fs, comp, op, delay):
    r = loop_response(fs, delay_compensator(comp, delay))
    att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(r.z_rms))
    mg = margins(fs, comp, delay, scales=MARGIN_SCALES)
    gm = gain_margin_of(mg["scales"], mg["spectral_radius"])
    print(f"{tag}: base {att[11:14].min():.2f} dB, RWA {att[8:11].min():.2f} dB, sensors {att[:8].min():.2f} dB, "
          f"{float(np.max(r.u_peak)):.2f} V 3-sigma, gain margin {gm:.2f}x, stable with +1 delay "
          f"{mg['spectral_radius_extra_delay'] is not None and mg['spectral_radius_extra_delay'] < 1}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--order", type=int, default=40)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--r", type=float, default=3e-3)
    ap.add_argument("--model-weight", type=float, default=0.3)
    ap.add_argument("--learning-rate", type=float, default=0.02)
    a = ap.parse_args()
    cfg = cfgmod.load_config("controllers")
    d = cfgmod.design_from_config(cfg)
    d = realistic_design(d, 0.005, layout=cfgmod.get(cfg, "controllers.layout"))
    d = dataclasses.replace(d)
    _, prob = problem_from_config(cfg, d)
    ev = evaluation_plant(d, aa_order=2, aa_cut_hz=2000.0, full=reduced_plant(d, f_max_hz=np.inf))
    fs = sample_fast(ev, prob.tau, prob.N, prob.W)
    op = loop_response(fs, dvf_compensator(0.0, prob.tau, prob.N))
    w = H2Weights(base=1.0, rwa=1.0, r=a.r, noise=3.0, input_noise=3.0, rolloff_hz=250.0)
    full = lqg_compensator(fs, w, op.z_rms, op.y_rms, N=prob.N, delay=1)
    red, _ = balanced_truncation(full, a.order)
    report("full-order robust LQG", fs, full, op, 1)
    report(f"reduced to {a.order}", fs, red, op, 1)
    # the H2 cost of the synthesis: z weights over the open-loop variances, r on the voltages
    wz = np.asarray(z_weights(w, op.z_rms, 8))
    Cz = np.asarray(fs.Cz)
    Q = Cz.T @ (wz[:, None] * Cz)
    R = a.r * np.eye(8)
    mw = a.model_weight
    t = time.perf_counter()
    res, hist = design_dynamic(fs, red, Q, R, steps=a.steps, learning_rate=a.learning_rate, delay=1,
                               models=((1.0, 0, 1.0), (0.5, 0, mw), (2.0, 0, mw), (1.0, 1, mw)), time_invariant=True)
    print(f"refinement: {a.steps} steps in {time.perf_counter() - t:.1f} s, objective {hist[0]:.4f} -> "
          f"{hist.min():.4f}", flush=True)
    report("refined", fs, res, op, 1)


if __name__ == "__main__":
    main()
