"""The realistic workload of ``benchmarks/run.py``: one platform on the evaluation plant.

The evaluation of :func:`jaxplat.realistic.realistic_response` (plant build from the
design with every mode, fast sampling, periodic covariance, the decay rates at 1x and
2x) is what ``jaxplat run montecarlo`` (the default evaluation plant), the controllers
study and the robust co-design spend their time on.  Measured here:

* :func:`bench_realistic`: for the PPF bank (:data:`jaxplat.optim.robust.PPF_REF`) and for
  the robust H2 compensator (:func:`jaxplat.control.synthesis.lqg_compensator`, the
  weights of :data:`jaxplat.control.synthesis.ROBUST_FAMILY` with ``r = 3e-3``), the jitted
  jaxplat evaluation against ``scipy_realistic.evaluate`` (plant build by the SciPy FE
  model and ``eigh`` of every mode, ZOH and Van Loan by ``expm``,
  ``solve_discrete_lyapunov``), interleaved, plus the jaxplat stages apart with their
  FLOP counts (the profile of docs/performance.md);
* :func:`mc_cores_worker`: the Monte Carlo throughput of the realistic sample through
  :func:`jaxplat.runtime.batching.run_batched` as the CLI runs it (``configure(cpu_devices=
  "cores")``), in a process pinned to one core and in one with every core.

The SciPy side receives the continuous loop plant (evaluation plant, AA filters, the
shaping filter of the disturbance) as arrays: the evaluation plant's assembly from the
modes (static correction, filters; O(n^2 m) flop) is not re-implemented there, its FE
model and eigensolver are (``scipy_reference``).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

#: The plants: the Monte Carlo's evaluation plant (modes below 8 kHz exact, the rest by their
#: static correction) and the plant with every mode of the FE model exact; 0.5 % modal damping.
PLANTS = dict(evaluation_8khz=8000.0, every_mode=float("inf"))
MODAL_ZETA = 0.005
#: The robust H2 weights (ROBUST_FAMILY's noise, input noise and roll-off) at r = 3e-3.
LQG_R = 3e-3


def workload(n_sub: int = 1, f_max_hz: float = PLANTS["evaluation_8khz"]):
    """``(nominal design, RealisticLoop, {"ppf": comp, "lqg": comp})`` (undelayed compensators)."""
    import jax.numpy as jnp

    from jaxplat.control.controllers import ppf_compensator
    from jaxplat.control.synthesis import ROBUST_FAMILY, H2Weights, lqg_compensator
    from jaxplat.design import paper_design
    from jaxplat.optim.problem import paper_sampling
    from jaxplat.optim.robust import PPF_REF
    from jaxplat.plant.evalplant import realistic_design
    from jaxplat.realistic import realistic_loop, realistic_response

    paper = paper_design(n_sub, beam_theory="euler_bernoulli")  # the beam theory of scipy_reference
    tau, N, W = paper_sampling(paper)
    nominal = realistic_design(paper, MODAL_ZETA)
    loop = realistic_loop(nominal, tau=tau, N=N, W=W, f_max_hz=f_max_hz)
    ppf = ppf_compensator(*PPF_REF, loop.tau, loop.N)
    rr = realistic_response(nominal, ppf, loop, with_open=True)
    fam = {k: v[0] for k, v in ROBUST_FAMILY.items() if k != "r"}
    w = H2Weights(base=1.0, rwa=1.0, r=jnp.asarray(LQG_R), **fam)
    lqg = lqg_compensator(rr.fs, w, rr.open.z_rms, rr.open.y_rms, N=loop.N, delay=loop.delay_steps)
    return nominal, loop, dict(ppf=ppf, lqg=lqg)


def loop_plant_arrays(design, loop) -> dict:
    """The continuous loop plant that ``sample_fast`` samples, as NumPy arrays (SciPy's input)."""
    from jaxplat.plant.disturbance import band_limit_filter, shaped_output, shaped_plant
    from jaxplat.plant.evalplant import evaluation_plant_from_model
    from jaxplat.plant.statespace import projected_plant

    full = projected_plant(design, loop.n_all, form="projected")
    ev = evaluation_plant_from_model(full, loop.n_modes, loop.aa_order, loop.aa_cut_hz, sensor=loop.sensor)
    filt = band_limit_filter(loop.f_band, q=ev.plant.E.shape[1])
    pl, Cz = shaped_plant(ev.plant, filt), shaped_output(ev.Cz, filt, ev.Dzw)
    scale = np.concatenate([np.asarray(ev.scale), np.ones(filt.Af.shape[0])])
    a = {k: np.asarray(getattr(pl, k)) for k in ("A", "B", "E", "C")}
    return dict(a, Cz=np.asarray(Cz), Dzu=np.asarray(ev.Dzu), W=np.asarray(loop.W), scale=scale,
                delta=float(loop.tau) / int(loop.N))


def comp_arrays(comp):
    """``(Ac, Bc, Cc, Dc)`` of a time-invariant compensator (its first copy)."""
    return tuple(np.asarray(x)[0] for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))


def agreement(rr, sp: dict) -> dict:
    """Largest relative differences of jaxplat's result ``rr`` and SciPy's ``sp``."""
    def rel(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))

    cl = rr.closed
    return dict(z_rms=rel(cl.z_rms, sp["z_rms"]), u_rms=rel(cl.u_rms, sp["u_rms"]), y_rms=rel(cl.y_rms, sp["y_rms"]),
                spectral_radius=rel(cl.spectral_radius, sp["spectral_radius"]),
                decay=rel(np.min(np.asarray(rr.decay)), sp["decay"]),
                decay_2x=rel(np.min(np.asarray(rr.decay_2x)), sp["decay_2x"]),
                omega=rel(np.asarray(rr.full.omega), sp["modal"]["omega"]) if "modal" in sp else None)


def _flops(n: int, nc: int, m: int, p: int, N: int, k: int, n_dof: int) -> dict:
    """Leading-order flop counts of the jaxplat stages (dense; a matrix product is 2 n^3)."""
    nt = n + nc
    ex = lambda s: 2 * s**3 * (6 + k)  # noqa: E731  degree-12 Taylor (~6 products) + k squarings
    return dict(
        plant_build=int(2 * 9 * n_dof**3),  # generalized eigh (reduction + tridiagonal + back-substitution)
        sampling=int(ex(n + m) + ex(2 * n) + 4 * n**3 * k + ex(n + 3)),  # ZOH, Van Loan, noise doubling, held input
        loop_response=int(N * (2 * nt**3) * 3 + 2 * nt**3 * 2 * 30 + 10 * nt**3),  # Q_tau, Xi_l; dlyap; eigvals
        decays_1x_2x=int(2 * (N * 2 * nt**3 + 10 * nt**3)),  # two monodromies + eigvals
    )


def bench_realistic(repeats: int, plants=tuple(PLANTS)) -> dict:
    """jaxplat's realistic evaluation vs the SciPy re-analysis (both controllers, each plant of
    ``plants``), and the stage profile."""
    res = {name: _bench_plant(PLANTS[name], repeats) for name in plants}
    res["realistic_eval_speedup_vs_scipy"] = min(v["controllers"][c]["speedup_vs_scipy"]
                                                 for v in res.values() for c in v["controllers"])
    return res


def _bench_plant(f_max_hz: float, repeats: int) -> dict:
    import jax
    import scipy_realistic as sp_r
    import scipy_reference as sr
    from run import interleaved  # the harness's timing loop

    from jaxplat.control.compensator import delay_compensator, scale_compensator
    from jaxplat.control.loop import closed_loop_periodic, loop_response, sample_fast
    from jaxplat.control.sampling import balanced_monodromy
    from jaxplat.kernels.numerics import decay_rates
    from jaxplat.plant.evalplant import evaluation_plant_from_model
    from jaxplat.plant.statespace import projected_plant
    from jaxplat.realistic import realistic_response

    nominal, loop, comps = workload(f_max_hz=f_max_hz)
    p = sr.params_from_design(nominal)
    lp = loop_plant_arrays(nominal, loop)
    out = dict(f_max_hz=f_max_hz, n_modes_exact=int(loop.n_modes), n_modes=int(loop.n_all),
               squarings=int(loop.squarings), tau=float(loop.tau), N=int(loop.N),
               plant_states=int(lp["A"].shape[0]), controllers={})
    f = jax.jit(lambda d, c: realistic_response(d, c, loop))
    args = (nominal.n_sub, lp)
    kw = dict(delay=loop.delay_steps, N=loop.N, tau=loop.tau, margin=loop.gain_margin)
    for name, comp in comps.items():
        t0 = time.perf_counter()
        fc = f.lower(nominal, comp).compile()
        c_s = time.perf_counter() - t0
        ca = comp_arrays(comp)
        rr = fc(nominal, comp)
        ref = sp_r.evaluate(p, *args, ca, **kw)
        bil = sp_r.evaluate(p, *args, ca, build=False, method="bilinear", **kw)
        t = interleaved(dict(
            jaxplat=lambda fc=fc, comp=comp: fc(nominal, comp),
            scipy=lambda ca=ca: sp_r.evaluate(p, *args, ca, **kw),
            scipy_loop_only=lambda ca=ca: sp_r.evaluate(p, *args, ca, build=False, **kw),
            scipy_loop_only_bilinear_dlyap=lambda ca=ca: sp_r.evaluate(p, *args, ca, build=False,
                                                                      method="bilinear", **kw)), repeats)
        nc = int(delay_compensator(comp, loop.delay_steps).Ac.shape[1])
        out["controllers"][name] = dict(
            timings=t, compile_s=c_s, compensator_states=int(comp.Ac.shape[1]), loop_states=int(lp["A"].shape[0] + nc),
            speedup_vs_scipy=t["scipy"]["median"] / t["jaxplat"]["median"],
            speedup_vs_scipy_loop_only=t["scipy_loop_only"]["median"] / t["jaxplat"]["median"],
            agreement=agreement(rr, ref), bilinear_dlyap_agreement=agreement(rr, bil), stable=bool(rr.closed.stable))
        print(f"    realistic f_max {f_max_hz:g} Hz {name}: jaxplat {t['jaxplat']['median'] * 1e3:.1f} ms, scipy "
              f"{t['scipy']['median'] * 1e3:.1f} ms (loop only {t['scipy_loop_only']['median'] * 1e3:.1f} ms)",
              file=sys.stderr, flush=True)
    # the profile: each stage jitted apart, with its flop count
    fe = jax.jit(lambda d: projected_plant(d, loop.n_all, form="projected"))
    fb = jax.jit(lambda d: evaluation_plant_from_model(projected_plant(d, loop.n_all, form="projected"),
                                                       loop.n_modes, loop.aa_order, loop.aa_cut_hz,
                                                       sensor=loop.sensor))
    ev = fb(nominal)
    fs_f = jax.jit(lambda ev: sample_fast(ev, loop.tau, loop.N, loop.W, f_band=loop.f_band, k=loop.squarings))
    fs = fs_f(ev)
    prof = {}
    for name, comp in comps.items():
        c = delay_compensator(comp, loop.delay_steps)
        fl = jax.jit(loop_response)
        # the decay rates of realistic_response: eigenvalues of the balanced monodromy at 1x and 2x
        fd = jax.jit(lambda fs, c: [decay_rates(balanced_monodromy(fs, closed_loop_periodic(fs, cc)[1]), loop.tau)
                                    for cc in (c, scale_compensator(c, loop.gain_margin))])
        stages = dict(eigensolver_all_modes=lambda: fe(nominal), plant_build=lambda: fb(nominal),
                      sampling=lambda: fs_f(ev), loop_response=lambda fl=fl, c=c: fl(fs, c),
                      decays_1x_2x=lambda fd=fd, c=c: fd(fs, c))
        t = interleaved(stages, repeats)
        n, m = fs.Gamma.shape
        fl_ = _flops(n, int(c.Ac.shape[1]), m, int(fs.C.shape[0]), loop.N, loop.squarings, int(loop.n_all))
        prof[name] = {k: dict(median_s=v["median"], flop=fl_.get(k),
                              gflop_per_s=(fl_[k] / v["median"] / 1e9 if k in fl_ else None))
                      for k, v in t.items()}
    out["profile"] = prof
    return out


def mc_cores_worker(n: int, one_core: bool) -> dict:
    """Realistic Monte Carlo samples/s as ``jaxplat run montecarlo`` runs them (``configure(cpu_devices=
    "cores")``, ``strategy="vmap"`` requested): pinned to one core, or on every core."""
    if one_core:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxplat.runtime import xla

    st = xla.configure(cpu_devices="cores")
    from jaxplat.montecarlo import MonteCarloStudy
    from jaxplat.runtime.batching import run_batched

    nominal, loop, comps = workload()
    study = MonteCarloStudy(nominal=nominal, K=comps["ppf"], tau=loop.tau, W=loop.W, plant="evaluation", loop=loop)
    fn = study.sample_fn()
    chunk = max(1, n // len(jax.devices()))
    _, tm0 = run_batched(fn, n, chunk=chunk, strategy="vmap", progress=False, watchdog_s=None)  # compiles
    out, tm = run_batched(fn, n, chunk=chunk, strategy="vmap", progress=False, watchdog_s=None)
    return dict(samples=n, devices=tm["devices"], cores=xla.cpu_cores(), cpu_devices=st.cpu_devices,
                strategy=tm["strategy"], fallback=tm.get("fallback"), compile_s=tm0["compile_s"],
                run_s=tm["run_s"], samples_per_s=n / tm["run_s"], runtime=xla.runtime_record(),
                spectral_radius=np.asarray(out["spectral_radius"]).tolist())


def bench_robust_step(repeats: int) -> dict:
    """One value-and-gradient of the default ``jaxplat run robust`` merit (S = ``robust.samples``, 16),
    its compile, and the problem setup, as the study builds them (its modules are only called)."""
    import jax
    import jax.numpy as jnp
    from run import interleaved

    from jaxplat.app import config as cfgmod
    from jaxplat.app.studies.robust import robust_problem_from_config
    from jaxplat.optim import init_params
    from jaxplat.optim.robust import ppf_theta
    from jaxplat.optim.solver import constraint_names, merit

    cfg = cfgmod.load_config("robust")
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    t0 = time.perf_counter()
    prob, limits = robust_problem_from_config(cfg)
    setup_s = time.perf_counter() - t0
    dt = prob.base.geometry.radius.dtype
    theta0 = ppf_theta(float(get("robust.ppf_gain")), float(get("robust.ppf_f_hz")), float(get("robust.ppf_zeta")),
                       max(prob.groups) + 1, dt)
    p0 = init_params(prob.base, theta0, mode=get("robust.mode"), split=True, gain_scale=1.0)
    lam = jnp.zeros(len(constraint_names(prob)), dtype=dt)
    mu = jnp.asarray(float(get("robust.mu0")), dt)
    vg = jax.jit(jax.value_and_grad(merit, has_aux=True))
    t0 = time.perf_counter()
    comp = vg.lower(p0, lam, mu, prob, limits).compile()
    compile_s = time.perf_counter() - t0
    (val, _), g = comp(p0, lam, mu, prob, limits)
    finite = bool(np.isfinite(float(val)) and all(np.all(np.isfinite(np.asarray(x)))
                                                  for x in jax.tree_util.tree_leaves(g)))
    t = interleaved(dict(value_and_grad=lambda: comp(p0, lam, mu, prob, limits)), repeats)
    return dict(samples=int(prob.samples), n_modes_objective=int(prob.loop.n_modes), setup_s=setup_s,
                compile_s=compile_s, timings=t, merit=float(val), gradient_finite=finite,
                robust_step_s=t["value_and_grad"]["median"], robust_compile_s=compile_s)
