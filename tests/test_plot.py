"""Figures build without pyplot and save readable PNGs."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from jaxplat import plot
from jaxplat.design import paper_design

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def design():
    return paper_design()


def _saved(fig, path):
    assert isinstance(fig, Figure)
    p = plot.save(fig, path, dpi=60)
    data = p.read_bytes()
    assert data[:8] == PNG and len(data) > 5000
    return p


def test_geometry(design, tmp_path):
    fig = plot.plot_geometry(design)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x (mm)" and ax.get_zlabel() == "z (mm)"
    _saved(fig, tmp_path / "geometry.png")


def test_geometry_into_existing_axes(design):
    fig = Figure()
    ax = fig.add_subplot(projection="3d")
    assert plot.plot_geometry(design, ax=ax, labels=False) is fig


def test_modes(design, tmp_path):
    fig = plot.plot_modes(design, n=6)
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 6
    assert titles[0].startswith("Mode 1: 46.01 Hz") and "(rock)" in titles[0]
    assert "(torsion)" in titles[3]
    _saved(fig, tmp_path / "modes.png")


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_frf_time_psd_history(tmp_path):
    f = np.geomspace(1, 1000, 200)
    s = 2j * np.pi * f
    h = 1.0 / (s[:, None, None] ** 2 + 2 * 0.01 * 300 * s[:, None, None] + 300.0**2) * np.ones((1, 8, 3))
    fig = plot.plot_frf(f, h, 0.1 * h, labels=[f"sensor {i + 1}" for i in range(8)],
                        input_labels=["w_x", "w_y", "w_z"], ylabel="|H| (dB re 1 V/N)")
    # magnitude and phase per input; the 8 outputs in 8 distinct colours
    assert len(fig.axes) == 6 and fig.axes[-1].get_xlabel() == "frequency (Hz)"
    assert fig.axes[1].get_ylabel() == "phase (deg)"
    colours = {tuple(ln.get_color()) if not isinstance(ln.get_color(), str) else ln.get_color()
               for ln in fig.axes[0].get_lines()}
    assert len(colours) == 8
    assert len(plot.plot_frf(f, h, phase=False).axes) == 3
    _saved(fig, tmp_path / "frf.png")

    t = np.linspace(0, 0.1, 500)
    y = np.sin(2 * np.pi * 46 * t)[:, None] * np.arange(1, 9)
    fig = plot.plot_time_histories(t, y, [f"sensor {i + 1}" for i in range(8)], "Sensors", "voltage (V)", Y2=0.1 * y)
    assert sum(ax.get_visible() for ax in fig.axes) == 8
    _saved(fig, tmp_path / "time.png")
    fig = plot.plot_time_histories(t, y[:, :3], ["F_x", "F_y", "F_z"], "Disturbance", "force (N)")
    assert len(fig.axes) == 3

    fig = plot.plot_psd(f, np.abs(h[:, :, 0]) ** 2, P2=np.abs(0.1 * h[:, :, 0]) ** 2)
    _saved(fig, tmp_path / "psd.png")

    fig = plot.plot_history({"cost": np.geomspace(1e3, 1, 50), "rho": np.linspace(0.99, 0.9, 50), "note": "x"})
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 2
    assert fig.axes[0].get_yscale() == "log"
    _saved(fig, tmp_path / "history.png")
    with pytest.raises(ValueError, match="no numeric series"):
        plot.plot_history({"a": "text"})


def test_no_pyplot_state():
    import sys

    assert "matplotlib.pyplot" not in sys.modules or not __import__("matplotlib.pyplot").pyplot.get_fignums()


def test_frf_leaves_out_the_round_off_floor_of_a_zero_cross_term():
    """A cross term at 1e-17 (-340 dB: zero up to round-off) beside a direct term near 0 dB: the
    panel's scale follows the direct term and the floor is not drawn."""
    import matplotlib

    matplotlib.use("Agg")
    from jaxplat.plot.base import plot_frf

    f = np.logspace(0, 3, 50)
    h = np.zeros((50, 2, 1), complex)
    h[:, 0, 0] = 1.0 / (1.0 + 1j * f / 100.0)
    h[:, 1, 0] = 1e-17 * (1 + 0.5j)
    fig = plot_frf(f, h, phase=True)
    ax_mag = fig.axes[0]
    lo, hi = ax_mag.get_ylim()
    assert lo > -200.0 and hi < 20.0, (lo, hi)
    y_cross = ax_mag.get_lines()[1].get_ydata()
    assert np.all(np.isnan(y_cross)) and np.all(np.isfinite(ax_mag.get_lines()[0].get_ydata()))
    assert np.all(np.isnan(fig.axes[1].get_lines()[1].get_ydata()))  # its phase neither
