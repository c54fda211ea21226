"""How far the PPF gains of a robust-study design can go: base force and stability vs a gain factor.

Scales both channel groups' PPF gains of the design a ``jaxplat run robust --out RUN``
wrote by ``factor`` and evaluates the nominal platform on the objective's plant (the
study's realistic plant): base-force attenuation re the paper design's open loop (worst
axis, dB), the smallest closed-loop decay rate (1/s) and whether the loop is stable.  A
design is "2x-stable" at factor ``f`` when the loop is stable at ``2 f``.

Run:  python experiments/robust_gain_sweep.py RUN
"""

import sys

from jaxplat.runtime import xla as xla_runtime

xla_runtime.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxplat.app.studies.robust import load_run  # noqa: E402
from jaxplat.optim.robust import controller_of  # noqa: E402
from jaxplat.plant.evalplant import z_slices  # noqa: E402
from jaxplat.realistic import realistic_response  # noqa: E402

FACTORS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)


def main(run: str):
    prob, _, d, theta = load_run(run)
    p = 8

    @jax.jit
    def at(th):
        rr = realistic_response(d, controller_of(th, prob), prob.loop)
        z = rr.closed.z_rms
        att = 20 * jnp.log10(prob.ref["base"] / z[z_slices(p).base])
        return jnp.min(att), jnp.min(rr.decay), rr.closed.stable, jnp.max(rr.closed.u_peak)

    print("factor  base force re paper (dB)  min decay (1/s)  stable  3-sigma V")
    for f in FACTORS:
        a, dr, st, v = (np.asarray(x) for x in at(theta.at[:, 0].add(np.log(f))))
        print(f"{f:6.2f}  {float(a):24.2f}  {float(dr):15.3f}  {bool(st)!s:6}  {float(v):8.2f}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
