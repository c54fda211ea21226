"""Finite-difference step of the robust gradient check: error against reverse mode vs the step.

The decay-rate outputs of the robust problem (``g`` entries 8 and 9) come from monodromy
eigenvalues within 3e-4 of the unit circle; this script shows that the finite
differences' error against ``jax.jacrev`` grows as ``1/h`` (round-off), on the paper
design with the reference PPF bank, differentiating along the six PPF parameters.
Columns: log objective, g[decay_rate], g[decay_rate_2x], the decay rates at 1x and 2x.

Run:  python experiments/robust_gradient_steps.py      (about 5 minutes on 2 cores)
"""

import dataclasses

from jaxplat.runtime import xla as xla_runtime

xla_runtime.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxplat.app.studies.robust import robust_problem_from_config  # noqa: E402
from jaxplat.design import paper_design  # noqa: E402
from jaxplat.optim import init_params  # noqa: E402
from jaxplat.optim.problem import paper_sampling  # noqa: E402
from jaxplat.optim.robust import ppf_theta, robust_evaluate  # noqa: E402
from jaxplat.plant.scatter import Scatter  # noqa: E402


def main():
    d = paper_design()
    tau, N, W = paper_sampling(d)
    prob, lim = robust_problem_from_config({"experiment": {"kind": "robust"}}, base=d, tau=tau, N=N, W=W,
                                           samples=1, scatter=Scatter().scaled(0.0), f_obj_hz=8000.0)
    params = init_params(prob.base, ppf_theta(dtype=jnp.float64), split=True, gain_scale=1.0)

    def F(th):
        J, g, aux = robust_evaluate(dataclasses.replace(params, gains=th), prob, lim)
        return jnp.stack([jnp.log(J), g[8], g[9], aux["decay"][0], aux["decay_2x"][0]])

    Fj = jax.jit(F)
    th0 = params.gains
    jac = np.asarray(jax.jit(jax.jacrev(F))(th0)).reshape(5, -1)
    print("F0", np.asarray(Fj(th0)))
    for h in (1e-2, 3e-3, 1e-3, 1e-4, 1e-5, 1e-6):
        cols = []
        for j in range(th0.size):
            e = jnp.asarray(np.eye(th0.size)[j].reshape(th0.shape))
            d1 = (np.asarray(Fj(th0 + h * e)) - np.asarray(Fj(th0 - h * e))) / (2 * h)
            d2 = (np.asarray(Fj(th0 + h / 2 * e)) - np.asarray(Fj(th0 - h / 2 * e))) / h
            cols.append((4 * d2 - d1) / 3)
        err = np.linalg.norm(jac - np.stack(cols, 1), axis=1) / np.linalg.norm(jac, axis=1)
        print(f"h={h:g}", " ".join(f"{x:.2e}" for x in err), flush=True)


if __name__ == "__main__":
    main()
