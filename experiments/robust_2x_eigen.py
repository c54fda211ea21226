"""Where the closed loop of a robust-study design loses its 2x gain margin.

For the nominal platform and ``n`` scattered ones (the validation seed) of the design a
``jaxplat run robust --out RUN`` wrote, prints the six largest eigenvalues (magnitude,
angle as a frequency) of the one-period monodromy at 2x the PPF gains on the plant with
every mode, and which structural modes their eigenvectors live in ("rest": the share in
the AA-filter, disturbance-filter and controller states).

Run:  python experiments/robust_2x_eigen.py RUN [n]
"""

import sys

from jaxplat.runtime import xla as xla_runtime

xla_runtime.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxplat.app.studies.robust import load_run  # noqa: E402
from jaxplat.control.compensator import delay_compensator, scale_compensator  # noqa: E402
from jaxplat.control.loop import closed_loop_periodic, sample_fast  # noqa: E402
from jaxplat.control.sampling import balanced_monodromy  # noqa: E402
from jaxplat.optim.robust import controller_of  # noqa: E402
from jaxplat.plant.evalplant import evaluation_plant_from_model  # noqa: E402
from jaxplat.plant.scatter import sample_design, sample_key  # noqa: E402
from jaxplat.plant.statespace import projected_plant  # noqa: E402


def main(run: str, n: int):
    prob, _, d0, theta = load_run(run)
    comp = delay_compensator(controller_of(theta, prob), prob.loop.delay_steps)

    @jax.jit
    def mono_of(d):
        full = projected_plant(d, prob.loop.n_all, form="projected")
        ev = evaluation_plant_from_model(full, prob.loop.n_all, prob.loop.aa_order, prob.loop.aa_cut_hz)
        fs = sample_fast(ev, prob.loop.tau, prob.loop.N, prob.loop.W, f_band=prob.loop.f_band, k=prob.squarings_full, noise="none")
        m = balanced_monodromy(fs, closed_loop_periodic(fs, scale_compensator(comp, prob.loop.gain_margin))[1])
        return m, jnp.sqrt(full.omega2) / (2 * np.pi)

    r = prob.loop.n_all
    for i in range(-1, n):
        d = d0 if i < 0 else sample_design(d0, sample_key(1_000_003, i), prob.scatter)
        m, f = (np.asarray(x) for x in mono_of(d))
        lam, V = np.linalg.eig(m)
        print("nominal" if i < 0 else f"sample {i}")
        for j in np.argsort(-np.abs(lam))[:6]:
            v = V[:, j]
            tot = np.sum(np.abs(v) ** 2)
            e = np.abs(v[:r]) ** 2 + np.abs(v[r:2 * r]) ** 2
            top = int(np.argmax(e))
            print(f"  |lambda| = {abs(lam[j]):.5f}, angle {np.angle(lam[j]) / 2 / np.pi / prob.loop.tau:8.1f} Hz, "
                  f"mode {top} ({f[top]:.0f} Hz, share {e[top] / tot:.2f}), rest {np.sum(np.abs(v[2 * r:]) ** 2) / tot:.2f}",
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 12)
