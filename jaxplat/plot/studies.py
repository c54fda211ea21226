"""Figures of the studies: RWA sweeps (waterfall, Campbell, RMS vs speed), Monte Carlo
histograms, the Pareto front and before/after geometry."""

from __future__ import annotations

import matplotlib.ticker as mticker
import numpy as np
from matplotlib import colors

from ..plant.disturbance import HarmonicWheel
from ..rwa import SENSORS, TYPES, harmonic_table
from .base import figure, plot_geometry, style

__all__ = ["plot_waterfall", "plot_campbell", "plot_sweep", "plot_montecarlo_histograms", "plot_pareto",
           "plot_geometry_pair", "plot_controller_pareto", "plot_controller_frf", "plot_synthesis_pareto"]


def plot_waterfall(sw_open: dict, sw_closed: dict | None, mode_freqs, *, group=SENSORS, f_max=None,
                   title="Waterfall: sensor response to the wheel harmonics", unit="V",
                   closed_label="closed loop (POF)"):
    """Response vs wheel speed and frequency: each harmonic at ``(h rpm/60, rpm)``, coloured
    by its amplitude (dB, root-sum-square over the ``group`` outputs), open | closed loop."""
    sets = [("open loop", sw_open)] + ([(closed_label, sw_closed)] if sw_closed is not None else [])
    amps = [np.sqrt(np.sum(s["h0_abs"][..., group] ** 2, axis=-1)) for _, s in sets]
    db = [20 * np.log10(np.maximum(a, 1e-300)) for a in amps]
    pos = np.concatenate([x[np.isfinite(x) & (a > 0)] for x, a in zip(db, amps, strict=True)])
    vmax = float(np.max(pos)) if pos.size else 0.0
    vmin = vmax - 80.0
    f_all = sw_open["freqs_hz"]
    f_max = float(np.max(f_all)) if f_max is None else float(f_max)
    with style():
        fig = figure((4.2 * len(sets) + 1.0, 4.2))
        axs = fig.subplots(1, len(sets), sharey=True, squeeze=False)[0]
        for ax, (name, s), d in zip(axs, sets, db, strict=True):
            rpm = np.broadcast_to(s["rpm"][:, None], s["freqs_hz"].shape)
            order = np.argsort(d.ravel())
            sc = ax.scatter(s["freqs_hz"].ravel()[order], rpm.ravel()[order], c=d.ravel()[order], s=3,
                            cmap="viridis", norm=colors.Normalize(vmin, vmax), linewidths=0)
            for fm in mode_freqs:
                ax.axvline(fm, color="#b2182b", lw=0.6, ls="--")
            ax.set_xlim(0, f_max)
            ax.set_xlabel("frequency (Hz)")
            ax.set_title(name)
        axs[0].set_ylabel("wheel speed (rpm)")
        fig.colorbar(sc, ax=list(axs), label=f"amplitude (dB re 1 {unit})")
        fig.suptitle(title)
    return fig


def plot_campbell(wheel: HarmonicWheel, rpm_max, mode_freqs, *, crossings=None, f_max=None, rpm_min=0.0):
    """Campbell diagram: harmonic lines ``h rpm / 60`` (one colour and line style per harmonic
    family, each ratio labelled at the right edge) vs the platform modes (dashed, labelled with
    their number and frequency at the left edge; a label closer than 3.5 % of the axis to one
    already placed is left out), the crossings marked."""
    h, _, _, kind = harmonic_table(wheel)
    colours = {0: "#4c6a8a", 1: "#e07b1a", 2: "#2ca02c"}
    # a ratio present in two families draws the same line twice: wide and solid under, thin and
    # dashed over, so that both show
    lines = {0: dict(lw=2.2, ls="-", alpha=0.55), 1: dict(lw=1.0, ls="--", alpha=0.9), 2: dict(lw=0.8, ls=":", alpha=1.0)}
    r = np.array([rpm_min, rpm_max], dtype=float)
    f_max = float(max(np.max(mode_freqs) * 1.1, np.max(h) * rpm_max / 60.0 * 0.5)) if f_max is None else f_max
    with style():
        fig = figure((6.4, 4.4))
        ax = fig.add_subplot(1, 1, 1)
        seen = set()
        labelled = []  # heights (Hz) of the harmonic labels already placed at the right edge
        for hi, ki in sorted(zip(h, kind, strict=True)):
            lab = TYPES[ki].replace("_", " ") if ki not in seen else None
            seen.add(ki)
            ax.plot(r, hi * r / 60.0, color=colours[ki], label=lab, **lines[ki])
            y_end = hi * r[1] / 60.0
            # one label per height band: close harmonics would print on top of each other
            if y_end <= f_max and all(abs(y_end - y0) > 0.035 * f_max for y0 in labelled):
                labelled.append(y_end)
                ax.annotate(f"{hi:g}", (r[1], y_end), fontsize=6, color=colours[ki],
                            xytext=(2, 0), textcoords="offset points", annotation_clip=False)
        placed = []  # heights of the mode labels already placed at the left edge
        uniq, first, count = np.unique(np.round(np.asarray(mode_freqs, dtype=float), 6), return_index=True,
                                       return_counts=True)
        for j, (fm, i0, c) in enumerate(zip(uniq, first, count, strict=True)):
            ax.axhline(fm, color="#b2182b", lw=0.8, ls="--", label="platform modes" if j == 0 else None)
            if fm <= f_max and all(abs(fm - y0) > 0.035 * f_max for y0 in placed):
                placed.append(fm)
                name = f"mode {i0 + 1}" if c == 1 else f"modes {i0 + 1}-{i0 + c}"
                ax.annotate(f"{name}: {fm:.4g} Hz", (rpm_min, fm), fontsize=6, color="#b2182b",
                            xytext=(2, 1.5), textcoords="offset points", va="bottom")
        if crossings:
            ax.plot([c["rpm"] for c in crossings], [c["frequency_hz"] for c in crossings], "o", ms=3,
                    mfc="none", mec="k", label="crossings")
        ax.set_xlim(rpm_min, rpm_max)
        ax.set_ylim(0, f_max)
        ax.set_xlabel("wheel speed (rpm)")
        ax.set_ylabel("frequency (Hz)")
        ax.set_title(f"Campbell diagram ({wheel.name or 'wheel'})")
        ax.legend(loc="upper left", fontsize=7)
    return fig


def plot_sweep(rpm, groups: dict, closed_label: str = "closed loop (POF)"):
    """RMS vs wheel speed, open vs closed: ``groups = {title: (open (S,), closed (S,), unit)}``."""
    with style():
        fig = figure((6.4, 2.2 * len(groups) + 0.4))
        axs = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (name, (o, c, unit)) in zip(axs, groups.items(), strict=True):
            # zero RMS (the wheel at rest) has no place on a log axis: leave it out
            ax.semilogy(rpm, np.where(np.asarray(o) > 0, o, np.nan), label="open loop")
            ax.semilogy(rpm, np.where(np.asarray(c) > 0, c, np.nan), ls="--", label=closed_label)
            ax.set_ylabel(f"RMS ({unit})")
            ax.set_title(name)
        axs[0].legend()
        axs[-1].set_xlabel("wheel speed (rpm)")
    return fig


def plot_montecarlo_histograms(out: dict, stats: dict, nominal_att=None) -> dict:
    """Monte Carlo histograms: ``{file stem: Figure}`` (minimum attenuation, per sensor,
    natural frequencies, spectral radius); ``out`` the per-sample arrays, ``stats`` from
    :func:`jaxplat.montecarlo.statistics`."""

    att = np.asarray(out["attenuation_db"])
    stable = np.asarray(out["stable"], bool)
    amin = att.min(axis=1)[stable]
    figs = {}
    with style():
        fig = figure((6.0, 3.6))
        ax = fig.add_subplot(1, 1, 1)
        if amin.size:
            ax.hist(amin, bins=max(10, min(60, int(np.sqrt(amin.size) * 2))), color="#4c6a8a", alpha=0.85)
        q = stats["attenuation_db_quantiles"]
        for name, ls in (("p5", ":"), ("p50", "-"), ("p95", ":")):
            if q[name] is not None:
                ax.axvline(q[name], color="k", ls=ls, lw=1.0, label=f"{name} = {q[name]:.2f} dB")
        if nominal_att is not None:
            ax.axvline(nominal_att, color="#b2182b", lw=1.2, label=f"nominal = {nominal_att:.2f} dB")
        ax.set_xlabel("minimum-over-sensors attenuation (dB)")
        ax.set_ylabel("samples")
        ax.set_title(f"Monte Carlo: {stats['samples']} samples, stable {100 * stats['stable_fraction']:.1f} %")
        ax.legend()
        figs["hist_min_attenuation"] = fig

        fig = figure((8.0, 4.5))
        axs = fig.subplots(2, 4, sharex=True)
        for j, a in enumerate(axs.ravel()):
            v = att[stable, j]
            if v.size:
                a.hist(v, bins=30, color="#e07b1a", alpha=0.85)
            a.set_title(f"sensor {j + 1}")
            if j >= 4:
                a.set_xlabel("attenuation (dB)")
        fig.suptitle("Attenuation per sensor (stable samples)")
        figs["hist_attenuation_per_sensor"] = fig

        fr = np.asarray(out["frequencies_hz"])
        fig = figure((8.0, 4.5))
        axs = fig.subplots(2, 3)
        for j, a in enumerate(axs.ravel()[: fr.shape[1]]):
            a.hist(fr[:, j], bins=30, color="#4c6a8a", alpha=0.85)
            a.set_title(f"mode {j + 1}")
            a.set_xlabel("frequency (Hz)")
        fig.suptitle("Natural frequencies")
        figs["hist_frequencies"] = fig

        fig = figure((6.0, 3.4))
        ax = fig.add_subplot(1, 1, 1)
        ax.hist(np.asarray(out["spectral_radius"]), bins=40, color="#7f7f7f")
        ax.axvline(1.0, color="#b2182b", lw=1.0, label="stability limit")
        ax.set_xlabel("closed-loop spectral radius")
        ax.set_ylabel("samples")
        ax.legend()
        figs["hist_spectral_radius"] = fig
    return figs


_PARETO_AXES = (("voltage", "3-sigma voltage limit (V)"), ("mass", "mass limit (x paper design)"))


def _pareto_panels(pres: dict, title: str, draw):
    """The voltage- and mass-limit panels of a Pareto figure; ``draw(ax, pts, levels)`` fills one."""
    with style():
        fig = figure((9.0, 3.6))
        for i, (key, xlabel) in enumerate(_PARETO_AXES):
            if key not in pres:
                continue
            ax = fig.add_subplot(1, 2, i + 1)
            pts = pres[key]
            draw(ax, pts, [p["level"] for p in pts])
            if key == "voltage":
                ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("attenuation re paper open loop (dB)")
        fig.suptitle(title)
    return fig


def plot_pareto(pres: dict):
    """Pareto study: attenuation vs constraint level (``pres = {"voltage": [...], "mass": [...]}``,
    the points of ``jaxplat run optimize``'s ``pareto.json``)."""

    def draw(ax, pts, x):
        for lab, k in (("objective (-dB)", "objective_attenuation_db"),
                       ("RWA x (dB)", "rwa_attenuation_db_x"), ("sensor 1 (dB)", "sensor1_attenuation_db"),
                       ("sensor 5 (dB)", "sensor5_attenuation_db")):
            ax.plot(x, [p[k] for p in pts], marker="o", label=lab)
        feas = [p for p in pts if not p["feasible"]]
        if feas:
            ax.plot([p["level"] for p in feas], [p["objective_attenuation_db"] for p in feas], "kx",
                    ms=9, label="infeasible")
        ax.legend(frameon=False, fontsize=7)

    return _pareto_panels(pres, "Pareto study: attenuation vs constraint level", draw)


def plot_robust_pareto(pres: dict):
    """Robust Pareto fronts: base-force attenuation (median of fresh samples, dB re the paper
    design's open loop) and the feasible fraction against the voltage and the mass limit
    (``pres`` = ``jaxplat run robust``'s ``pareto.json``)."""

    def draw(ax, pts, x):
        y = [np.nan if p["base_force_attenuation_db_re_paper"] is None else
             p["base_force_attenuation_db_re_paper"]["p50"] for p in pts]
        ax.plot(x, y, marker="o", label="base force, median (dB)")
        bad = [(xi, yi) for xi, yi, p in zip(x, y, pts, strict=True) if p["feasible_fraction"] < 0.99]
        if bad:
            ax.plot(*zip(*bad, strict=True), "kx", ms=9, label="< 99 % of samples feasible")
        ax2 = ax.twinx()
        ax2.plot(x, [p["feasible_fraction"] for p in pts], color="#999999", ls="--", label="feasible fraction")
        ax2.set_ylim(0, 1.05)
        ax2.set_ylabel("feasible fraction")
        ax.legend(frameon=False, fontsize=7, loc="upper left")

    return _pareto_panels(pres, "Robust Pareto fronts (warm-started from the optimum)", draw)


def plot_geometry_pair(design0, design1, titles=("initial design", "optimised design")):
    """Two designs side by side in 3-D (before/after an optimisation)."""
    with style():
        fig = figure((11.0, 5.0))
        for i, (d, t) in enumerate(((design0, titles[0]), (design1, titles[1]))):
            ax = fig.add_subplot(1, 2, i + 1, projection="3d")
            plot_geometry(d, ax=ax, labels=False, title=t)
    return fig


def plot_controller_pareto(sweeps: dict, voltage_limit: float = 50.0):
    """Base-force attenuation against 3-sigma voltage per controller structure, on the
    evaluation plant, for the gains stable at 2x (``jaxplat run controllers``'s sweeps)."""
    with style():
        fig = figure((6.4, 4.2))
        ax = fig.add_subplot(1, 1, 1)
        for name, pts in sweeps.items():
            xy = sorted((p["evaluation_plant"]["voltage_3sigma_v"], p["evaluation_plant"]["base_force_attenuation_db"])
                        for p in pts if p["evaluation_plant"]["stable_2x"] and "voltage_3sigma_v" in p["evaluation_plant"])
            if xy:
                xs, ys = zip(*xy, strict=True)
                ax.plot(xs, ys, "o-", label=name)
        ax.axhline(10.0, color="k", ls=":", lw=0.8, label="target 10 dB")
        ax.axvline(voltage_limit, color="#b2182b", ls=":", lw=0.8, label=f"{voltage_limit:g} V")
        ax.set_xscale("log")
        ax.set_xlabel("worst actuator 3-sigma voltage (V)")
        ax.set_ylabel("base-force attenuation, worst axis (dB)")
        ax.set_title("Evaluation plant, gains stable at 2x")
        ax.legend(fontsize=7)
    return fig


def plot_controller_frf(freqs_hz, h_open, h_closed: dict):
    """RWA vertical translation and base force per newton of vertical disturbance, open
    loop against each structure's best closed loop (``|H|`` of :func:`jaxplat.control.loop.loop_frf`)."""
    with style():
        fig = figure((10.0, 4.0))
        axs = fig.subplots(1, 2)
        for ax, (row, col, lab) in zip(axs, ((10, 2, "RWA z / F_z (m/N)"), (13, 2, "base F_z / F_z (N/N)")),
                                       strict=True):
            ax.loglog(freqs_hz, h_open[:, row, col], "k", lw=1.2, label="open loop")
            for name, h in h_closed.items():
                ax.loglog(freqs_hz, h[:, row, col], lw=1.0, label=name)
            ax.set_xlabel("frequency (Hz)")
            ax.set_title(lab)
        axs[0].legend(fontsize=7)
    return fig


def plot_synthesis_pareto(candidates, rows, sweeps, bound, voltage_limit: float = 50.0):
    """The synthesis on the evaluation plant (``jaxplat run controllers``): worst-axis base-force
    attenuation against the gain margin (left) and against the 3-sigma voltage (right), for the
    robust H2 family, the textbook LQG, PPF and the other rows, with the full-state LQR bound."""
    bpts = sorted((b["voltage_3sigma_v"], b["base_force_attenuation_db"]) for b in bound.values())
    with style():
        fig = figure((11.0, 4.2))
        ax1, ax2 = fig.subplots(1, 2)
        fam = [c for c in candidates if "base_force_attenuation_db" in c["evaluation"]]
        ax1.plot([c["gain_margin"] for c in fam], [c["evaluation"]["base_force_attenuation_db"] for c in fam],
                 "o", color="#2166ac", label="robust H2 family")
        ax2.scatter([c["evaluation"]["voltage_3sigma_v"] for c in fam],
                    [c["evaluation"]["base_force_attenuation_db"] for c in fam], c=[c["gain_margin"] for c in fam],
                    cmap="viridis", vmin=1.0, vmax=2.0, marker="o", label="robust H2 family (colour: gain margin)")
        for name, r in rows.items():
            m = r["evaluation_plant"]
            if "base_force_attenuation_db" not in m:
                continue
            ax1.plot([m.get("gain_margin", 0.0)], [m["base_force_attenuation_db"]], "s", ms=5, label=name)
            if name in ("LQG", "robust H2") or name.startswith("robust H2 ("):
                ax2.plot([m["voltage_3sigma_v"]], [m["base_force_attenuation_db"]], "s", ms=6, mfc="none",
                         label=f"{name} (margin {m.get('gain_margin', 0.0):.2g}x)")
        for name, pts in sweeps.items():
            if not name.startswith("PPF"):
                continue
            xy = sorted((p["evaluation_plant"]["voltage_3sigma_v"], p["evaluation_plant"]["base_force_attenuation_db"])
                        for p in pts if "voltage_3sigma_v" in p["evaluation_plant"])
            if xy:
                ax2.plot(*zip(*xy, strict=True), "s-", color="#b35806", label=f"{name} sweep")
        for v, b in bpts:
            ax1.axhline(b, color="k", ls=":", lw=0.8)
            ax1.text(1.02, b, f" LQR bound {v:.3g} V", fontsize=6, va="bottom")
        if bpts:
            ax2.plot(*zip(*bpts, strict=True), "k^--", label="full-state LQR bound")
        ax1.set_xlabel("gain margin g (stable on [1/g, g], all channels)")
        ax1.set_ylabel("base-force attenuation, worst axis (dB)")
        ax1.set_xlim(-0.05, 2.3)
        ax1.legend(fontsize=6)
        ax2.axvline(voltage_limit, color="#b2182b", ls=":", lw=0.8)
        ax2.set_xscale("log")
        ax2.xaxis.set_major_formatter(mticker.ScalarFormatter())
        ax2.xaxis.set_minor_formatter(mticker.NullFormatter())
        ax2.set_xlabel("worst actuator 3-sigma voltage (V)")
        ax2.set_title("Evaluation plant")
        ax2.legend(fontsize=6)
    return fig
