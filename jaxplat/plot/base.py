"""Figures: platform geometry, mode shapes, FRFs, time histories, PSDs, optimisation histories.

Every function builds and returns a :class:`matplotlib.figure.Figure` directly
(no ``pyplot``, no global figure state, any backend); :func:`save` writes a PNG.
Axes are labelled with units; lengths are drawn in mm.  The style is applied
with a temporary ``rc_context`` while a figure is built.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = [
    "STYLE",
    "style",
    "figure",
    "plot_geometry",
    "plot_modes",
    "plot_frf",
    "plot_time_histories",
    "plot_psd",
    "plot_history",
    "save",
]

#: rc parameters used while building figures.
STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.2,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": 100,
}

_C_AL = "#4c6a8a"  # aluminium beams
_C_PZT = "#e07b1a"  # piezo beams
_C_LINK = "#7f7f7f"  # rigid links
_C_RWA = "#b2182b"  # RWA node
_C_BASE = "#222222"  # clamped nodes
_C_UNDEF = "#b4b4b4"  # undeformed frame
_MM = 1e3


def style():
    """The package's matplotlib style as a temporary ``rc_context`` (``with style(): ...``)."""
    import matplotlib as mpl

    return mpl.rc_context(STYLE)


def figure(figsize):
    """A new :class:`matplotlib.figure.Figure` (constrained layout, no pyplot state)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def _geometry_arrays(design):
    from ..design import CLAMPED_NODES, LINKED_NODES, RWA_NODE
    from ..structure.frame import element_data

    data = element_data(design)
    msh = data["mesh"]
    return dict(
        xyz=np.asarray(data["xyz"], dtype=np.float64),
        R=np.asarray(data["R"], dtype=np.float64),
        L=np.asarray(data["L"], dtype=np.float64),
        conn=np.asarray(msh.conn),
        beam=np.asarray(msh.beam),
        piezo=set(int(b) for b in design.piezo.beams),
        rwa=RWA_NODE - 1,
        slaves=[n - 1 for n in LINKED_NODES],
        clamped=[n - 1 for n in CLAMPED_NODES],
    )


def _set_3d_limits(ax, pts):
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    pad = 0.06 * span.max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_zlim(lo[2] - pad, hi[2] + pad)
    ax.set_box_aspect(tuple(span + 2 * pad))


def _label_3d(ax, compact=False):
    if compact:
        ax.set_xlabel("x (mm)", labelpad=-8)
        ax.set_ylabel("y (mm)", labelpad=-8)
        ax.set_zlabel("z (mm)", labelpad=-8)
        ax.tick_params(axis="both", which="major", pad=-3, labelsize=6)
    else:
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")


def _draw_frame(ax, g, pts, *, color_undeformed=None, lw=1.6, labels=False, legend=True):
    """Draw elements (polylines ``pts[e]`` (k, 3) in mm), rigid links and special nodes."""
    seen = set()
    for e, line in enumerate(pts["elements"]):
        is_p = int(g["beam"][e]) in g["piezo"]
        if color_undeformed:
            c, w, lab = color_undeformed, 0.9, None
        else:
            c, w = (_C_PZT, lw * 1.8) if is_p else (_C_AL, lw)
            lab = ("piezo beam (PZT pair)" if is_p else "aluminium beam")
            lab = None if lab in seen else lab
            seen.add(lab)
        ax.plot(line[:, 0], line[:, 1], line[:, 2], color=c, lw=w, label=lab,
                solid_capstyle="round")
    nodes = pts["nodes"]
    r = nodes[g["rwa"]]
    for k, s in enumerate(g["slaves"]):
        p = nodes[s]
        ax.plot([r[0], p[0]], [r[1], p[1]], [r[2], p[2]], color=color_undeformed or _C_LINK, lw=0.9,
                ls="--", label=None if (color_undeformed or k) else "rigid link")
    if color_undeformed:
        return
    ax.scatter(*r, s=70, marker="s", color=_C_RWA, depthshade=False, label="RWA centroid (node 1)", zorder=5)
    base = nodes[g["clamped"]]
    ax.scatter(base[:, 0], base[:, 1], base[:, 2], s=36, marker="^", color=_C_BASE, depthshade=False,
               label="clamped (nodes 22-25)")
    if labels:
        n_paper = min(25, nodes.shape[0])
        ax.scatter(nodes[:n_paper, 0], nodes[:n_paper, 1], nodes[:n_paper, 2], s=6, color="k", depthshade=False)
        for i in range(n_paper):
            ax.text(*nodes[i], f" {i + 1}", fontsize=6, color="#333333")
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(0.0, 1.0), frameon=False)


def _straight(g, nodes):
    return [np.stack([nodes[i], nodes[j]]) for i, j in g["conn"]]


def plot_geometry(design, ax=None, *, labels: bool = True, title: str | None = None):
    """3-D view of the frame: beams (piezo beams highlighted), rigid links, RWA and base nodes.

    Args:
        design: the platform.
        ax: an existing 3-D axes to draw into (its figure is returned); default: a new figure.
        labels: number the paper's nodes 1-25.
        title: axes title (default: a summary of the model).

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    g = _geometry_arrays(design)
    with style():
        if ax is None:
            fig = figure((6.4, 5.4))
            ax = fig.add_subplot(1, 1, 1, projection="3d")
        else:
            fig = ax.figure
        nodes = g["xyz"] * _MM
        _draw_frame(ax, g, {"nodes": nodes, "elements": _straight(g, nodes)}, labels=labels)
        _set_3d_limits(ax, nodes)
        _label_3d(ax)
        ax.view_init(elev=22, azim=-58)
        ax.set_title(title or f"Platform geometry: {len(g['conn'])} elements, {len(nodes)} nodes "
                              f"(n_sub = {design.n_sub})")
    return fig


def _hermite_polylines(g, u, scale, n_pts=9):
    """Deformed element polylines (mm) from nodal displacements u (n_nodes, 6), cubic Hermite."""
    from ..structure.frame import hermite

    s = np.linspace(0.0, 1.0, n_pts)
    lines = []
    for e, (i, j) in enumerate(g["conn"]):
        R, L = g["R"][e], g["L"][e]
        n1, n2, n3, n4 = np.asarray(hermite(s * L, L)[0])  # n2, n4 carry the factor L
        ti, tj = R @ u[i, :3], R @ u[j, :3]
        ri, rj = R @ u[i, 3:], R @ u[j, 3:]
        ul = (1 - s) * ti[0] + s * tj[0]
        vl = n1 * ti[1] + n2 * ri[2] + n3 * tj[1] + n4 * rj[2]
        wl = n1 * ti[2] - n2 * ri[1] + n3 * tj[2] - n4 * rj[1]
        disp = np.stack([ul, vl, wl], axis=1) @ R  # local -> global (rows of R are local axes)
        base = g["xyz"][i][None] + s[:, None] * (g["xyz"][j] - g["xyz"][i])[None]
        lines.append((base + scale * disp) * _MM)
    return lines


def plot_modes(design, n: int = 6, scale: float | None = None, *, ncols: int | None = None, modes=None):
    """Mode shapes, one 3-D panel per mode: deformed (coloured) over undeformed (grey).

    Every node's displacement comes from ``Modes.full_shapes()`` (slave nodes 2-5 move
    with the RWA, base nodes stay at rest); elements are drawn as cubic Hermite curves
    from their end translations and rotations.

    Args:
        design: the platform.
        n: number of modes.
        scale: displacement magnification; default: the largest nodal translation of
            each mode is drawn as 20 % of the frame's size.
        ncols: panels per row (default 3).
        modes: precomputed :class:`jaxplat.structure.modal.Modes` (at least ``n``), optional.

    Returns:
        The :class:`~matplotlib.figure.Figure`; panel titles give frequency and kind.
    """
    from ..structure.modal import checked_modes, classify_modes

    m = modes if modes is not None else checked_modes(design, n)
    kinds = classify_modes(m, design)
    freqs = np.asarray(m.frequencies_hz, dtype=np.float64)
    n = min(n, len(freqs))
    full = np.asarray(m.full_shapes(), dtype=np.float64)
    g = _geometry_arrays(design)
    n_nodes = g["xyz"].shape[0]
    size = float(np.max(np.ptp(g["xyz"], axis=0)))
    ncols = ncols or min(3, n)
    nrows = int(np.ceil(n / ncols))
    with style():
        fig = figure((4.2 * ncols, 3.7 * nrows))
        for k in range(n):
            ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
            u = full[:, k].reshape(n_nodes, 6)
            umax = float(np.max(np.linalg.norm(u[:, :3], axis=1)))
            big = np.argmax(np.abs(u[:, :3]).ravel())
            sign = 1.0 if u[:, :3].ravel()[big] >= 0 else -1.0
            sc = scale if scale is not None else (0.2 * size / umax if umax > 0 else 0.0)
            nodes0 = g["xyz"] * _MM
            _draw_frame(ax, g, {"nodes": nodes0, "elements": _straight(g, nodes0)}, color_undeformed=_C_UNDEF)
            lines = _hermite_polylines(g, sign * u, sc)
            nodes1 = (g["xyz"] + sc * sign * u[:, :3]) * _MM
            _draw_frame(ax, g, {"nodes": nodes1, "elements": lines}, legend=False)
            _set_3d_limits(ax, np.concatenate([nodes0, nodes1] + lines))
            _label_3d(ax, compact=True)
            ax.view_init(elev=22, azim=-58)
            ax.set_title(f"Mode {k + 1}: {freqs[k]:.2f} Hz ({kinds[k]}), displacement x{sc:.3g}")
        fig.suptitle(f"Mode shapes (deformed over undeformed, n_sub = {design.n_sub})", fontsize=11)
    return fig


def _as3(h):
    h = np.asarray(h)
    if h.ndim == 1:
        return h[:, None, None]
    if h.ndim == 2:
        return h[:, :, None]
    return h


def _db(h):
    return 20.0 * np.log10(np.maximum(np.abs(h), 1e-300))


def plot_frf(freqs_hz, H_open, H_closed=None, labels=None, *, input_labels=None, title: str | None = None,
             ylabel: str = "|H| (dB)", legend=("open loop", "closed loop"), phase: bool = True,
             dynamic_range_db: float = 160.0):
    """Bode plot of frequency responses: magnitude (dB) and, with ``phase``, phase (deg), per input.

    Every output gets its own colour (a qualitative colour map) and marker-free line
    style cycle so that up to a dozen curves stay distinguishable; the closed-loop set
    is drawn in the same colour, thinner and dashed.

    Args:
        freqs_hz: (F,) frequencies, Hz.
        H_open: (F,), (F, p) or (F, p, q) complex responses.
        H_closed: optional second set of the same shape, drawn dashed in the same colours.
        labels: names of the p outputs (legend).
        input_labels: names of the q inputs (panel titles).
        title: figure title.  ylabel: magnitude axis label (give the units).
        legend: names of the two sets.
        phase: add a phase panel under each magnitude panel.
        dynamic_range_db: points more than this below the panel's largest magnitude are not
            drawn (magnitude and phase): the round-off floor of a cross term that is zero in
            exact arithmetic (-300 dB and below) would otherwise set the scale.
    """
    from matplotlib import colormaps

    f = np.asarray(freqs_hz, dtype=np.float64)
    ho = _as3(H_open)
    hc = _as3(H_closed) if H_closed is not None else None
    _, p, q = ho.shape
    labels = list(labels) if labels is not None else [f"output {i + 1}" for i in range(p)]
    cmap = colormaps["tab10" if p <= 10 else "tab20"]
    styles = ["-", "-", (0, (5, 1)), (0, (3, 1, 1, 1))]
    rows = q * (2 if phase else 1)
    with style():
        fig = figure((7.5, (2.4 if not phase else 1.9) * rows + 0.6))
        axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
        for j in range(q):
            am = axes[j * (2 if phase else 1)]
            ap = axes[j * 2 + 1] if phase else None
            top = max(float(np.max(_db(x[:, :, j]))) for x in ((ho,) if hc is None else (ho, hc)))
            floor = top - float(dynamic_range_db)

            def masked(h, floor=floor):
                db, ph = _db(h), np.degrees(np.unwrap(np.angle(h)))
                keep = db >= floor
                return np.where(keep, db, np.nan), np.where(keep, ph, np.nan)

            for i in range(p):
                c = cmap(i % cmap.N)
                ls = styles[(i // 10) % len(styles)]
                tag = f" ({legend[0]})" if hc is not None else ""
                mo, po = masked(ho[:, i, j])
                am.semilogx(f, mo, color=c, ls=ls, lw=1.3, label=f"{labels[i]}{tag}")
                if ap is not None:
                    ap.semilogx(f, po, color=c, ls=ls, lw=1.0)
                if hc is not None:
                    mc, pc = masked(hc[:, i, j])
                    am.semilogx(f, mc, ls="--", lw=0.9, color=c, label=f"{labels[i]} ({legend[1]})")
                    if ap is not None:
                        ap.semilogx(f, pc, ls="--", lw=0.8, color=c)
            am.set_ylabel(ylabel)
            if ap is not None:
                ap.set_ylabel("phase (deg)")
            if input_labels is not None:
                am.set_title(f"input {input_labels[j]}")
            am.set_xlim(f[0], f[-1])
        axes[-1].set_xlabel("frequency (Hz)")
        if p * (2 if hc is not None else 1) <= 24:
            axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                           ncol=2 if p * (2 if hc is not None else 1) > 12 else 1, fontsize=7)
        if title:
            fig.suptitle(title)
    return fig


def _grid(n):
    ncols = 1 if n <= 3 else 2
    return int(np.ceil(n / ncols)), ncols


def _grid_figure(n: int, row_height: float, pad: float, sharex: bool):
    """A figure with a grid of about ``n`` panels (one or two columns; the spare one hidden).

    Returns ``(fig, the n axes, (nrows, ncols))``; call it inside :func:`style`.
    """
    nrows, ncols = _grid(n)
    fig = figure((4.0 * ncols + 1.0, row_height * nrows + pad))
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n]), (nrows, ncols)


def _channel_grid(Y, Y2, labels, draw, *, title, ylabel, xlabel, legend, legend_loc, row_height, xlim=None):
    """One subplot per channel of ``Y`` (T,) or (T, c), ``Y2`` overlaid; ``draw(ax, v, colour, label)``
    draws one channel's series (the grid of :func:`plot_time_histories` and :func:`plot_psd`)."""
    y, y2 = (None if v is None else np.asarray(v, dtype=np.float64) for v in (Y, Y2))
    y = y[:, None] if y.ndim == 1 else y
    if y2 is not None and y2.ndim == 1:
        y2 = y2[:, None]
    c = y.shape[1]
    labels = list(labels) if labels is not None else [f"channel {i + 1}" for i in range(c)]
    with style():
        fig, axes, (nrows, ncols) = _grid_figure(c, row_height, 0.8, sharex=True)
        for i, ax in enumerate(axes):
            draw(ax, y[:, i], "#1f77b4", legend[0])
            if y2 is not None:
                draw(ax, y2[:, i], "#d62728", legend[1])
            ax.set_title(labels[i], fontsize=9)
            ax.set_ylabel(ylabel)
            if xlim:
                ax.set_xlim(*xlim)
            if i // ncols == nrows - 1 or i + ncols >= c:
                ax.set_xlabel(xlabel)
        if y2 is not None:
            axes[0].legend(loc=legend_loc, frameon=False)
        if title:
            fig.suptitle(title)
    return fig


def plot_time_histories(t, Y, labels=None, title: str | None = None, ylabel: str = "", *, Y2=None,
                        legend=("open loop", "closed loop"), xlabel: str = "time (s)"):
    """Grid of time histories, one subplot per channel (e.g. 8 sensors or 3 forces).

    Args:
        t: (T,) time, s.
        Y: (T,) or (T, c) signals.
        labels: c channel names (subplot titles).
        title: figure title.  ylabel: y-axis label with units.
        Y2: optional second set (T, c) overlaid (e.g. closed loop over open loop).
        legend: names of the two sets.
    """
    t = np.asarray(t, dtype=np.float64)

    def draw(ax, v, color, label):
        ax.plot(t, v, color=color, lw=0.8, label=label)

    return _channel_grid(Y, Y2, labels, draw, title=title, ylabel=ylabel, xlabel=xlabel, legend=legend,
                         legend_loc="upper right", row_height=1.7)


def plot_psd(f, P, labels=None, title: str | None = None, ylabel: str = "PSD (V$^2$/Hz)", *, P2=None,
             legend=("open loop", "closed loop"), xlim=None):
    """Power spectral densities on log axes, one subplot per channel (overlay ``P2``).

    Args:
        f: (F,) frequencies, Hz.  P: (F,) or (F, c) PSD.  P2: optional second set.
        labels, title, ylabel, legend: as in :func:`plot_time_histories`.
        xlim: optional (f_min, f_max).
    """
    f = np.asarray(f, dtype=np.float64)
    pos = f > 0

    def draw(ax, v, color, label):
        ax.loglog(f[pos], np.maximum(v[pos], 1e-300), color=color, lw=0.9, label=label)

    return _channel_grid(P, P2, labels, draw, title=title, ylabel=ylabel, xlabel="frequency (Hz)", legend=legend,
                         legend_loc="lower left", row_height=1.8, xlim=xlim)


def plot_history(history: dict, title: str | None = None, xlabel: str = "iteration", units: dict | None = None):
    """Optimisation history: one subplot per numeric series of ``history``.

    Args:
        history: ``{name: sequence}``; 1-D numeric series are plotted (others skipped),
            2-D series as several lines.  Positive series spanning more than two
            decades use a log scale.
        title: figure title.  xlabel: x-axis label.
        units: optional ``{name: unit}`` appended to the y labels.
    """
    units = units or {}
    series = {}
    for k, v in history.items():
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if a.ndim in (1, 2) and a.shape[0] > 0:
            series[k] = a
    if not series:
        raise ConfigError("plot_history: no numeric series in history "
                         f"(keys: {sorted(history)})")
    with style():
        fig, axes, _ = _grid_figure(len(series), 2.0, 0.6, sharex=False)
        for ax, (k, a) in zip(axes, series.items(), strict=True):
            ax.plot(np.arange(a.shape[0]), a, lw=1.0)
            finite = a[np.isfinite(a)]
            if finite.size and np.all(finite > 0) and finite.max() / finite.min() > 100:
                ax.set_yscale("log")
            ax.set_ylabel(k + (f" ({units[k]})" if k in units else ""))
            ax.set_xlabel(xlabel)
        if title:
            fig.suptitle(title)
    return fig


def save(fig, path, dpi: int = 120) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (parent directories created; a symbolic
    link at ``path`` is replaced, never written through; :mod:`jaxplat.io.atomic`).  Returns the path."""
    from ..io.atomic import replace_atomically

    path = Path(path)
    with replace_atomically(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path
