"""Controller structures on the design model and on the realistic evaluation plant (issue 12).

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 python experiments/controllers_study.py --out results/controllers_study

Writes ``study.json`` (every point of every sweep), ``table.md`` (one row per structure:
its best gain), ``pareto.png`` (base-force attenuation vs 3 sigma voltage, eval plant)
and ``frf.png`` (RWA translation and base force per newton, open vs closed loop).

Design model: 6 modes, the paper's Rayleigh damping, no AA filter, zero latency.
Evaluation plant: every mode of the FE model (102), 0.5 % modal damping, a one-Delta
computation delay and the AA filter below (2nd-order Butterworth, 2 kHz).  The
disturbance is the paper run's: 1 N RMS per axis, band-limited to 1 kHz
(:func:`jaxplat.disturbance.band_limit_filter`).  Attenuations are ``20 log10(open /
closed)`` of the RMS over the fast instants; "RWA" and "base" are the worst of the x,
y, z axes; a structure meets the target when it is stable at 2x its gains on the
evaluation plant with >= 20 dB on every sensor, >= 10 dB on RWA and base, <= 50 V.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxplat.controllers import (  # noqa: E402
    design_dynamic,
    dvf_compensator,
    lag_compensator,
    lowpass_dvf_compensator,
    pof_compensator,
    ppf_compensator,
)
from jaxplat.design import paper_design  # noqa: E402
from jaxplat.disturbance import white_noise_intensity  # noqa: E402
from jaxplat.loop import (  # noqa: E402
    delay_compensator,
    evaluation_plant,
    loop_frf,
    loop_response,
    sample_fast,
    scale_compensator,
)
from jaxplat.pof import design_pof  # noqa: E402
from jaxplat.statespace import reduced_plant  # noqa: E402

AA_ORDER, AA_CUT_HZ, DELAY = 2, 2000.0, 1


def designs(layout):
    d = paper_design()
    d = d.replace(piezo=replace(d.piezo, layout=layout))
    return d, d.replace(damping=replace(d.damping, model="modal"))


def metrics(fs, comp, op):
    r = loop_response(fs, comp)
    r2 = loop_response(fs, scale_compensator(comp, 2.0))
    out = dict(rho=float(r.spectral_radius), rho_2x=float(r2.spectral_radius), stable=bool(r.stable),
               stable_2x=bool(r2.stable))
    if r.stable:
        att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(r.z_rms))
        out.update(sens=att[:8].tolist(), sens_min=float(att[:8].min()), rwa=float(att[8:11].min()),
                   base=float(att[11:14].min()), v3s=float(np.max(np.asarray(r.u_peak))))
    return out


def meets(m):
    return (m.get("stable_2x", False) and m.get("sens_min", -1e9) >= 20 and m["rwa"] >= 10
            and m["base"] >= 10 and m["v3s"] <= 50)


def score(m):
    if not (m.get("stable_2x", False) and m.get("v3s", 1e9) <= 50):
        return -np.inf
    return min(m["sens_min"] - 20, m["rwa"] - 10, m["base"] - 10)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/controllers_study")
    ap.add_argument("--layout", default="bimorph_differential")
    ap.add_argument("--h2-steps", type=int, default=40)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()

    d_des, d_eval = designs(args.layout)
    from jaxplat.discrete import choose_tau_N

    red = reduced_plant(d_des, 6)
    tau, N = choose_tau_N(red.plant, samples_per_period=40.0)  # the paper run's rule
    W = jnp.eye(3) * white_noise_intensity(1.0, 1000.0)
    full_des = reduced_plant(d_des, f_max_hz=np.inf)
    full_eval = reduced_plant(d_eval, f_max_hz=np.inf)
    ev_des = evaluation_plant(d_des, n_modes=6, static=False, full=full_des)
    ev_eval = evaluation_plant(d_eval, aa_order=AA_ORDER, aa_cut_hz=AA_CUT_HZ, full=full_eval)
    fs = {"design": sample_fast(ev_des, tau, N, W), "eval": sample_fast(ev_eval, tau, N, W)}
    delay = {"design": 0, "eval": DELAY}
    op = {k: loop_response(v, dvf_compensator(0.0, tau, N)) for k, v in fs.items()}
    print(f"tau={tau:.6g} s, N={N}; eval plant {ev_eval.n_modes} modes, {ev_eval.plant.A.shape[0]} states "
          f"({time.time() - t0:.0f} s)", flush=True)

    # the paper's POF on this layout's 6-mode design model (Eq. 55 cost, paper weights)
    from jaxplat.pipeline import paper_problem

    prob = paper_problem(d_des)
    pof = design_pof(prob.sys, prob.plant.C, prob.Q, prob.R, X0=prob.X0, steps=300, learning_rate=0.02)
    K = pof.K

    structures = {
        "POF (paper weights)": (lambda s: pof_compensator(K * s, tau), [0.03, 0.1, 0.3, 1.0]),
        "DVF": (lambda g: dvf_compensator(g, tau, N), [0.03, 0.1, 0.3, 1.0, 3.0]),
        "low-pass DVF 300 Hz": (lambda g: lowpass_dvf_compensator(g, 300.0, 0.7, tau, N), [1, 3, 10, 30, 100]),
        "PPF 200 Hz": (lambda g: ppf_compensator(g, 200.0, 0.7, tau, N), [2e3, 5e3, 1e4, 1.5e4, 2e4]),
        "lag 300 Hz": (lambda g: lag_compensator(g, 300.0, tau, N), [1, 3, 10, 30]),
    }
    rows, sweeps, best_comp = [], {}, {}
    for name, (build, gains) in structures.items():
        pts = []
        for g in gains:
            c = build(g)
            pt = dict(gain=float(g))
            for k in fs:
                pt[k] = metrics(fs[k], delay_compensator(c, delay[k]), op[k])
            pts.append(pt)
            e = pt["eval"]
            print(f"{name:22s} g={g:<8.3g} eval: rho={e['rho']:.6f} rho2x={e['rho_2x']:.6f} "
                  f"sens={e.get('sens_min', np.nan):6.1f} rwa={e.get('rwa', np.nan):6.1f} "
                  f"base={e.get('base', np.nan):6.1f} V={e.get('v3s', np.inf):7.1f}", flush=True)
        sweeps[name] = pts
        i = int(np.argmax([score(p["eval"]) for p in pts]))
        if not np.isfinite(score(pts[i]["eval"])):
            i = len(pts) - 1 if name.startswith("POF") else 0  # POF: the design itself
        rows.append((name, pts[i]))
        best_comp[name] = build(pts[i]["gain"])

    # the paper's own case: POF on the opposite-face layout (its design model and its
    # evaluation plant), for reference against the numbers
    if args.layout != "opposite_face":
        p_des, p_eval = designs("opposite_face")
        prob_p = paper_problem(p_des)
        K_p = design_pof(prob_p.sys, prob_p.plant.C, prob_p.Q, prob_p.R, X0=prob_p.X0, steps=300,
                         learning_rate=0.02).K
        fs_p = {"design": sample_fast(evaluation_plant(p_des, n_modes=6, static=False), tau, N, W),
                "eval": sample_fast(evaluation_plant(p_eval, aa_order=AA_ORDER, aa_cut_hz=AA_CUT_HZ), tau, N, W)}
        op_p = {k: loop_response(v, dvf_compensator(0.0, tau, N)) for k, v in fs_p.items()}
        pt = dict(gain=1.0)
        for k in fs_p:
            pt[k] = metrics(fs_p[k], delay_compensator(pof_compensator(K_p, tau), delay[k]), op_p[k])
        rows.insert(0, ("POF, paper layout (opposite_face)", pt))
        sweeps["POF, paper layout (opposite_face)"] = [pt]

    # a general dynamic compensator: the best low-pass DVF refined by gradient on the H2 cost
    # of the design model (one-Delta delay included), then evaluated like the others
    fs_h2 = sample_fast(ev_des, tau, N, W, shaped=False, noise="held")
    Q = prob.Q
    R = prob.R
    c0 = best_comp["low-pass DVF 300 Hz"]
    try:
        c_h2, hist = design_dynamic(fs_h2, c0, Q, R, steps=args.h2_steps, learning_rate=0.02, delay=DELAY)
        pt = dict(gain=1.0, h2_history=[float(hist[0]), float(hist[-1])])
        for k in fs:
            pt[k] = metrics(fs[k], delay_compensator(c_h2, delay[k]), op[k])
        rows.append(("H2-refined order-16", pt))
        sweeps["H2-refined order-16"] = [pt]
        best_comp["H2-refined order-16"] = c_h2
    except ValueError as exc:  # the start was not stabilising on the design model
        print("H2 refinement skipped:", exc)

    def fmt(m, key, f="{:.1f}"):
        return f.format(m[key]) if key in m else "unstable"

    lines = ["| structure | gain | model | sensors 1-4 / 5-8 (dB, worst) | RWA (dB) | base (dB) | 3 sigma V "
             "| rho | rho at 2x | target |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, pt in rows:
        for k, label in (("design", "design model"), ("eval", "evaluation plant")):
            m = pt[k]
            sens = (f"{min(m['sens'][:4]):.1f} / {min(m['sens'][4:]):.1f}" if "sens" in m else "unstable")
            lines.append(f"| {name} | {pt['gain']:.3g} | {label} | {sens} | {fmt(m, 'rwa')} | {fmt(m, 'base')} "
                         f"| {fmt(m, 'v3s')} | {m['rho']:.6f} | {m['rho_2x']:.6f} | "
                         f"{'yes' if (k == 'eval' and meets(m)) else ('no' if k == 'eval' else '-')} |")
    table = "\n".join(lines)
    print(table)
    (out / "table.md").write_text(table + "\n")
    (out / "study.json").write_text(json.dumps(dict(layout=args.layout, tau=tau, N=N, aa=[AA_ORDER, AA_CUT_HZ],
                                                    delay_steps=DELAY, sweeps=sweeps), indent=1, default=float))

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        print("matplotlib missing: no figures")
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, pts in sweeps.items():
        xy = [(p["eval"]["v3s"], p["eval"]["base"]) for p in pts if p["eval"].get("stable_2x") and "v3s" in p["eval"]]
        if xy:
            xs, ys = zip(*sorted(xy), strict=True)
            ax.plot(xs, ys, "o-", label=name)
    ax.axhline(10, color="k", ls=":")
    ax.axvline(50, color="k", ls=":")
    ax.set_xscale("log")
    ax.set_xlabel("worst actuator 3 sigma voltage (V)")
    ax.set_ylabel("base force attenuation, worst axis (dB)")
    ax.set_title("evaluation plant, stable at 2x gains")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=120)

    fsw = sample_fast(ev_eval, tau, N, W, shaped=False)
    freqs = np.logspace(0, np.log10(0.45 / float(fsw.delta)), 500)
    h_open = np.abs(np.asarray(loop_frf(fsw, dvf_compensator(0.0, tau, N), freqs)))
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (row, col, lab) in zip(axs, ((10, 2, "RWA z / F_z (m/N)"), (13, 2, "base F_z / F_z (N/N)")), strict=True):
        ax.loglog(freqs, h_open[:, row, col], "k", lw=1, label="open loop")
        for name in ("DVF", "low-pass DVF 300 Hz", "PPF 200 Hz", "lag 300 Hz"):
            h = np.abs(np.asarray(loop_frf(fsw, delay_compensator(best_comp[name], DELAY), freqs)))
            ax.loglog(freqs, h[:, row, col], lw=1, label=name)
        ax.set_xlabel("Hz")
        ax.set_title(lab)
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "frf.png", dpi=120)
    print(f"done in {time.time() - t0:.0f} s -> {out}")


if __name__ == "__main__":
    main()
