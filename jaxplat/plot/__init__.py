"""Figures: platform geometry, mode shapes, FRFs, time histories, PSDs, histories, study figures.

Every function builds and returns a :class:`matplotlib.figure.Figure` directly (no
``pyplot``, no global figure state, any backend); :func:`save` writes a PNG.  Axes are
labelled with units; lengths are drawn in mm.  The style is applied with a temporary
``rc_context`` (:func:`style`) while a figure is built.  The studies only call these.
"""

from .base import (
    STYLE,
    figure,
    plot_frf,
    plot_geometry,
    plot_history,
    plot_modes,
    plot_psd,
    plot_time_histories,
    save,
    style,
)
from .studies import (
    plot_campbell,
    plot_controller_frf,
    plot_controller_pareto,
    plot_geometry_pair,
    plot_montecarlo_histograms,
    plot_pareto,
    plot_robust_pareto,
    plot_sweep,
    plot_synthesis_pareto,
    plot_waterfall,
)

__all__ = ["STYLE", "style", "figure", "save", "plot_geometry", "plot_modes", "plot_frf", "plot_time_histories",
           "plot_psd", "plot_history", "plot_waterfall", "plot_campbell", "plot_sweep",
           "plot_montecarlo_histograms", "plot_pareto", "plot_robust_pareto", "plot_geometry_pair", "plot_controller_pareto",
           "plot_synthesis_pareto", "plot_controller_frf"]
