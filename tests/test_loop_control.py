"""The realistic loop as python-control objects (:func:`jaxplat.io.loop_to_control`): python-control's
poles, disk margins and frequency responses of the exported loop against jaxplat's own."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat import io
from jaxplat.control.compensator import Compensator, delay_compensator, scale_compensator
from jaxplat.control.controllers import dvf_compensator
from jaxplat.control.loop import loop_frf, loop_response, sample_fast
from jaxplat.control.synthesis import disk_margin
from jaxplat.design import paper_design
from jaxplat.errors import ConfigError
from jaxplat.plant.evalplant import realistic_design
from jaxplat.realistic import realistic_loop, realistic_plant

control = pytest.importorskip("control")
jax.config.update("jax_enable_x64", True)

TAU, N = 1.27e-4, 4


@pytest.fixture(scope="module")
def loop():
    d = realistic_design(paper_design(), 0.005)
    lp = realistic_loop(d, tau=TAU, N=N, W=np.eye(3) * 5e-4, f_max_hz=np.inf)
    fs = sample_fast(realistic_plant(d, lp).ev, TAU, N, lp.W, shaped=False, k=lp.squarings, noise="none")
    # a compensator with memory: DVF through a first-order low-pass (time-invariant), one step of delay
    m = 8
    a = 0.6 * np.eye(m)
    undelayed = Compensator(Ac=jnp.asarray(np.broadcast_to(a, (N, m, m))), Bc=jnp.asarray(np.broadcast_to(np.eye(m), (N, m, m))),
                            Cc=jnp.asarray(np.broadcast_to(-0.04 * np.eye(m), (N, m, m))),
                            Dc=jnp.asarray(np.broadcast_to(-0.02 * np.eye(m), (N, m, m))), tau=jnp.asarray(TAU))
    return fs, undelayed


def test_python_control_sees_the_loop_jaxplat_designed(loop):
    fs, undelayed = loop
    running = delay_compensator(undelayed, 1)
    objs = io.loop_to_control(fs, running)
    closed, lp = objs["closed_loop"], objs["loop"]
    assert closed.dt == pytest.approx(TAU / N) and closed.ninputs == 3 and closed.noutputs == 14 + 8
    assert "base_fx_N" in closed.output_labels and "u1_V" in lp.input_labels
    # stability: the closed loop's poles against jaxplat's monodromy (M = A^N for a time-invariant loop)
    rho = float(loop_response(fs, running).spectral_radius)
    assert rho < 1.0
    assert float(np.max(np.abs(control.poles(closed)))) ** N == pytest.approx(rho, rel=1e-9)
    assert float(np.max(np.abs(control.poles(control.feedback(lp, np.eye(8)))))) ** N == pytest.approx(rho, rel=1e-9)
    # frequency response w -> z against jaxplat's loop_frf (same input: the held forces)
    f = np.array([20.0, 46.0, 123.3, 700.0, 3000.0])
    H = np.asarray(loop_frf(fs, running, f))
    resp = closed(np.exp(2j * np.pi * f * fs.delta))  # (outputs, inputs, F)
    np.testing.assert_allclose(np.moveaxis(resp[:14], -1, 0), H, rtol=1e-8, atol=1e-12 * np.max(np.abs(H)))
    # jaxplat's gain-scale margins (every output scaled together): python-control's poles of feedback(k L)
    for k in (0.5, 2.0):
        rho_k = float(loop_response(fs, scale_compensator(running, k)).spectral_radius)
        cl_k = control.feedback(k * lp, np.eye(8))
        assert float(np.max(np.abs(control.poles(cl_k)))) ** N == pytest.approx(rho_k, rel=1e-9), k
    # the disk margin at the plant input.  jaxplat's is the unstructured one, 1 / max sigma(S - I/2) with
    # S = (I + L)^-1: python-control's frequency response of the exported loop gives it again...
    mine = disk_margin(fs, undelayed, 1)
    grid = np.unique(np.concatenate([np.logspace(0, np.log10(0.999 * 0.5 / float(fs.delta)), 600), [mine["f_hz"]]]))
    zs = np.exp(2j * np.pi * grid * float(fs.delta))
    L = np.moveaxis(lp(zs), -1, 0)  # (F, 8, 8)
    alpha = [1.0 / np.linalg.norm(np.linalg.inv(np.eye(8) + x) - 0.5 * np.eye(8), 2) for x in L]
    assert float(np.min(alpha)) == pytest.approx(mine["alpha"], rel=1e-2)
    # ... and bounds from below python-control's multi-loop margin (the structured one, independent
    # perturbations per channel: mu over diagonal disks, needs slycot)
    if importlib.util.find_spec("slycot") is not None:
        dm = control.disk_margins(lp, 2 * np.pi * grid, skew=0.0, returnall=True)[0]
        assert mine["alpha"] <= float(np.min(dm)) * (1 + 1e-6)


def test_a_periodic_compensator_has_no_fast_rate_lti_form(loop):
    fs, _ = loop
    pof = dvf_compensator(0.1, TAU, N)
    pof = Compensator(Ac=pof.Ac, Bc=pof.Bc, Cc=pof.Cc, Dc=pof.Dc.at[1].multiply(2.0), tau=pof.tau)
    with pytest.raises(ConfigError, match="time-invariant"):
        io.loop_to_control(fs, pof)
