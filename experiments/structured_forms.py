"""The structured synthesis from the controllers study's start, one variant per run (docs/synthesis.md).

Builds the default `jaxplat run controllers` evaluation plant (every mode, 0.5 % modal damping,
one fast step of delay, 2 kHz AA filter), the robust H2 start (r 5e-3, noise 3, input noise 3,
roll-off 250 Hz) reduced to 40 states, and refines it with jaxplat.control.structured on the
default model set (1x, 0.5x, 0.71x, 1.41x, 2x, +1 delay) for a wall-time budget, judging the
best iterate on the plant with every mode (base force and RWA worst axis, sensors, 3-sigma
voltage, spectral radii at the nine margin scales and with +1 delay).

    python experiments/structured_forms.py --form proper --p 1 --modes 0 --seconds 3000
    python experiments/structured_forms.py --form register --p 8 --modes 66 --seconds 1200

Pin it to one core for timings (taskset -c 1, OPENBLAS_NUM_THREADS=1).
"""

import argparse
import dataclasses
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxplat.app import config as cfgmod  # noqa: E402
from jaxplat.app.studies.common import problem_from_config  # noqa: E402
from jaxplat.control import design_loops as DL  # noqa: E402
from jaxplat.control import structured as S  # noqa: E402
from jaxplat.control.controllers import dvf_compensator  # noqa: E402
from jaxplat.control.loop import loop_response, sample_fast  # noqa: E402
from jaxplat.control.synthesis import (  # noqa: E402
    MARGIN_SCALES,
    H2Weights,
    balanced_truncation,
    lqg_compensator,
    margins,
)
from jaxplat.plant.evalplant import evaluation_plant, realistic_design  # noqa: E402
from jaxplat.plant.statespace import reduced_plant  # noqa: E402


def plant_and_start():
    cfg = cfgmod.load_config("controllers")
    d = cfgmod.design_from_config(cfg)
    d_eval = realistic_design(d, 0.005, layout=cfgmod.get(cfg, "controllers.layout"))
    _, prob = problem_from_config(cfg, dataclasses.replace(d, piezo=d_eval.piezo))
    ev = evaluation_plant(d_eval, aa_order=2, aa_cut_hz=2000.0, full=reduced_plant(d_eval, f_max_hz=np.inf))
    fs = sample_fast(ev, prob.tau, prob.N, prob.W)
    op = loop_response(fs, dvf_compensator(0.0, prob.tau, prob.N))
    w = H2Weights(base=1.0, rwa=1.0, r=5e-3, noise=3.0, input_noise=3.0, rolloff_hz=250.0)
    full = lqg_compensator(fs, w, op.z_rms, op.y_rms, N=prob.N, delay=1)
    red, _ = balanced_truncation(full, 40)
    return fs, op, ev, red, prob


def judge(tag, fs, op, comp, t):
    r = loop_response(fs, comp)
    mg = margins(fs, comp, 0, scales=MARGIN_SCALES)
    if not bool(r.stable):
        print(f"{tag} ({t:.0f} s): unstable on every mode", flush=True)
        return
    att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(r.z_rms))
    print(f"{tag} ({t:.0f} s): base {att[11:14].min():.2f} dB, RWA {att[8:11].min():.2f} dB, sensors "
          f"{att[:8].min():.2f} dB, {float(np.max(r.u_peak)):.2f} V; spectral radius at the nine scales "
          f"{np.round(np.asarray(mg['spectral_radius'], float), 6).tolist()}, +1 delay "
          f"{mg['spectral_radius_extra_delay']}, slowest decay {mg['decay_rate_min']}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--form", default="proper", choices=S.FORMS)
    ap.add_argument("--p", type=float, default=1.0, help="smooth worst-axis exponent (1: sum over the axes)")
    ap.add_argument("--modes", type=int, default=0, help="design-model modes (0: every mode)")
    ap.add_argument("--seconds", type=float, default=1800.0)
    ap.add_argument("--barrier-decay", type=float, default=3.0)
    a = ap.parse_args()
    t0 = time.perf_counter()
    fs, op, ev, red, prob = plant_and_start()
    lp, kept = DL.truncate_loop(DL.design_loop(fs, op.z_rms), ev.n_modes, a.modes or ev.n_modes)
    print(f"plant and start: {time.perf_counter() - t0:.0f} s; design model {len(kept)} of {ev.n_modes} modes",
          flush=True)
    st = S.StructuredSettings(steps=1_000_000, max_seconds=a.seconds, form=a.form, delay=1, smooth_max_p=a.p,
                              barrier_decay=a.barrier_decay)
    res = S.synthesize(S.params_from_compensator(red, a.form), DL.stack_loops([lp]), st,
                       log=lambda fmt, *args: print(fmt % args, f"({time.perf_counter() - t0:.0f} s)", flush=True))
    print(f"{res['iterations']} iterations ({res['rejected']} rejected), {res['wall_time_s']:.0f} s: {res['result']}",
          flush=True)
    judge("judged on every mode", fs, op, S.running_compensator(res["params"], prob.N, prob.tau, 1, a.form),
          res["wall_time_s"])

if __name__ == "__main__":
    main()
