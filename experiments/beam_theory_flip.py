"""What flipping ``Design.beam_theory`` to "timoshenko" changes in the paper run.

For each theory, takes the controller a ``jaxplat run paper`` wrote (``controller.npz``)
and evaluates it on that theory's own paper design: sensor attenuation beside the RWA
centroid translation and the base force (open- vs closed-loop RMS, dB), on the 6-mode
design model (the paper's POF gains ``K``) and on the realistic evaluation plant (every
mode below 2 kHz; the spillover-aware gains ``K_spillover_aware``), both with the
band-limited disturbance.

Run:  python experiments/beam_theory_flip.py RUN_DIR_EB RUN_DIR_TIMOSHENKO
(the run directories of ``python -m jaxplat run paper --out DIR ...`` with the default
theory and with ``design.beam_theory = "timoshenko"``).
"""

import jax

jax.config.update("jax_enable_x64", True)

import json  # noqa: E402
import sys  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxplat.control.response import attenuation_db, steady_state_covariance  # noqa: E402
from jaxplat.design import paper_design  # noqa: E402
from jaxplat.paper import full_order_problem, paper_problem  # noqa: E402
from jaxplat.plant.disturbance import shaped_output  # noqa: E402


def evaluate(prob, K):
    red = prob.reduced
    plant = prob.shaped()
    cz = shaped_output(jnp.concatenate([red.Cz_rwa[:3], red.Cz_base], axis=0), prob.filt)
    op = steady_state_covariance(plant, jnp.zeros_like(K), prob.tau, prob.W, cz)
    cl = steady_state_covariance(plant, K, prob.tau, prob.W, cz)
    att_z = np.asarray(attenuation_db(op.output_rms, cl.output_rms))
    return dict(
        stable=bool(cl.stable), spectral_radius=float(cl.spectral_radius),
        sensor_attenuation_db=np.asarray(attenuation_db(op.sensor_rms, cl.sensor_rms)).round(3).tolist(),
        rwa_translation_attenuation_db=att_z[:3].round(3).tolist(),
        base_force_attenuation_db=att_z[3:].round(3).tolist(),
        rwa_translation_rms_open_m=np.asarray(op.output_rms[:3]).tolist(),
        base_force_rms_open_n=np.asarray(op.output_rms[3:]).tolist(),
        actuator_peak_3sigma_v=float(np.max(np.asarray(cl.actuator_peak))),
    )


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    out = {}
    for theory, run in zip(("euler_bernoulli", "timoshenko"), argv, strict=True):
        ctrl = np.load(f"{run}/controller.npz")
        d = paper_design(beam_theory=theory)
        prob = paper_problem(d, tau=float(ctrl["tau"]), N=int(ctrl["K"].shape[0]))
        res = dict(design_model_paper_K=evaluate(prob, jnp.asarray(ctrl["K"])))
        res["evaluation_plant_spillover_aware_K"] = evaluate(full_order_problem(prob),
                                                             jnp.asarray(ctrl["K_spillover_aware"]))
        out[theory] = res
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
