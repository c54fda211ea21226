"""Controller structures (jaxplat.control.controllers) in the periodic compensator form."""

import control
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from jaxplat.control.compensator import delay_compensator
from jaxplat.control.controllers import (
    controller_arrays,
    design_dynamic,
    dvf_compensator,
    h2_cost,
    lag_compensator,
    lowpass_dvf_compensator,
    pof_compensator,
    ppf_compensator,
)
from jaxplat.control.loop import closed_loop_periodic, sample_fast
from jaxplat.control.pof import closed_loop
from jaxplat.control.sampling import sample
from jaxplat.plant.evalplant import EvalPlant
from jaxplat.plant.statespace import modal_plant

TAU, N = 5e-4, 4


@pytest.fixture
def toy():
    omega = 2 * np.pi * np.array([46.0, 76.0, 198.0])
    b = 1e-4 * np.array([[2.0, -3.0], [7.7, 7.7], [1.0, -17.0]])
    e = 0.3 * np.array([[1.0, 0.2], [0.1, 1.0], [0.5, -0.4]])
    plant = modal_plant(jnp.asarray(omega), jnp.full(3, 0.005), jnp.asarray(b), jnp.asarray(50 * b.T / 1e-4),
                        jnp.asarray(e))
    ev = EvalPlant(plant=plant, Cz=plant.C, Dzu=jnp.zeros((2, 2)), Dzw=jnp.zeros((2, 2)),
                   scale=jnp.concatenate([jnp.ones(3), jnp.asarray(omega)]), aa_A=jnp.zeros((0, 0)),
                   aa_B=jnp.zeros((0, 1)), aa_C=jnp.zeros((1, 0)), n_modes=3)
    return plant, sample_fast(ev, TAU, N, 0.02 * np.eye(2), shaped=False)


def _ztf(comp, ch, f_hz):
    """Channel ch's discrete transfer value at frequency f of a time-invariant compensator."""
    Ac, Bc, Cc, Dc = (np.asarray(x[0]) for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))
    z = np.exp(2j * np.pi * f_hz * TAU / N)
    return (Cc @ np.linalg.solve(z * np.eye(Ac.shape[0]) - Ac, Bc) + Dc)[ch, ch]


def test_pof_compensator_reproduces_paper_closed_loop(toy):
    plant, fs = toy
    rng = np.random.default_rng(0)
    K = jnp.asarray(rng.normal(size=(N, 2, 2)) * 0.02)
    _, mono = closed_loop_periodic(fs, pof_compensator(K, TAU))
    a_cl = closed_loop(sample(plant, TAU, N), K, plant.C)
    n = plant.A.shape[0]
    np.testing.assert_allclose(np.asarray(mono)[:n, :n], np.asarray(a_cl), rtol=1e-10, atol=1e-13)
    # the register's column does not act: it is overwritten at l = 0
    assert np.all(np.asarray(mono)[:, n:] == 0)


@pytest.mark.parametrize("which", ["lowpass", "ppf", "ppf_charge", "lag"])
def test_filters_are_exact_zoh_of_their_continuous_transfer(which):
    g, f, z = 3.0, 120.0, 0.4
    w = 2 * np.pi * f
    if which == "lowpass":
        comp = lowpass_dvf_compensator(g, f, z, TAU, N, p=2)
        tf = control.tf([-g * w**2], [1, 2 * z * w, w**2])
    elif which == "ppf":
        wl = 2 * np.pi * 1.0
        comp = ppf_compensator(g, f, z, TAU, N, p=2)
        tf = control.tf([g * w**2], np.polymul([1, wl], [1, 2 * z * w, w**2]))
    elif which == "ppf_charge":  # on a charge (strain) signal: no integrator
        comp = ppf_compensator(g, f, z, TAU, N, p=2, integrate=False)
        tf = control.tf([g * w**2], [1, 2 * z * w, w**2])
    else:
        comp = lag_compensator(g, f, TAU, N, p=2)
        tf = control.tf([-g * w], [1, w])
    tfd = control.sample_system(tf, TAU / N, method="zoh")
    for fr in (5.0, 80.0, 400.0, 1500.0):
        zz = np.exp(2j * np.pi * fr * TAU / N)
        np.testing.assert_allclose(_ztf(comp, 1, fr), complex(tfd(zz)), rtol=1e-8)


def test_dvf_compensator_is_static_gain():
    c = dvf_compensator(jnp.asarray([1.0, 2.0]), TAU, N, m=2)
    assert c.n_states == 0
    np.testing.assert_allclose(np.asarray(c.Dc[2]), -np.diag([1.0, 2.0]))


# SciPy's direct solve reports a tiny rcond: the state units span 1e-9 .. 1e-3 (a scaling,
# not a near-singular equation); the result agrees with linalg.dlyap (doubling) to 1e-10.
@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_h2_cost_matches_scipy_lyapunov(toy):
    _, fs = toy
    comp = delay_compensator(lowpass_dvf_compensator(0.01, 300.0, 0.7, TAU, N, p=2), 1)
    Q = np.diag(np.r_[np.full(3, 1e12), np.full(3, 1e6)])
    R = 0.5 * np.eye(2)
    J = float(h2_cost(fs, comp, Q, R))
    a_l, mono = (np.asarray(x) for x in closed_loop_periodic(fs, comp))
    n, nt = 6, a_l.shape[1]
    qb = np.zeros((nt, nt))
    qb[:n, :n] = np.asarray(fs.Qd)
    s = np.zeros((nt, nt))
    for a in a_l:
        s = a @ s @ a.T + qb
    x = sl.solve_discrete_lyapunov(mono, s, method="direct")  # the default (bilinear) is inaccurate at rho ~ 1
    Cc, Dc = np.asarray(comp.Cc), np.asarray(comp.Dc)
    C = np.asarray(fs.C)
    tot = 0.0
    for lidx in range(N):
        gu = np.concatenate([Dc[lidx] @ C, Cc[lidx]], axis=1)
        tot += np.trace(Q @ x[:n, :n]) + np.trace(R @ gu @ x @ gu.T)
        x = a_l[lidx] @ x @ a_l[lidx].T + qb
    np.testing.assert_allclose(J, tot / N, rtol=1e-7)
    # unstable -> inf
    assert np.isinf(float(h2_cost(fs, delay_compensator(dvf_compensator(1e4, TAU, N, m=2), 1), Q, R)))


@pytest.mark.slow
def test_design_dynamic_lowers_the_cost_and_stays_stable(toy):
    _, fs = toy
    Q = np.diag(np.r_[np.full(3, 1e12), np.full(3, 1e6)])
    R = 0.5 * np.eye(2)
    # the gain 1.0 is a third of the best low-pass DVF gain on this plant (cost 5123 vs 5073)
    c0 = lowpass_dvf_compensator(1.0, 300.0, 0.7, TAU, N, p=2)
    j0 = float(h2_cost(fs, delay_compensator(c0, 1), Q, R))
    res, hist = design_dynamic(fs, c0, Q, R, steps=30, learning_rate=0.05)
    j1 = float(h2_cost(fs, delay_compensator(res, 1), Q, R))
    assert np.isfinite(j1) and j1 < j0  # measured: -0.3 % in 30 steps (Adam is slow here)
    assert hist.shape == (30,)
    with pytest.raises(ValueError, match="not stabilising"):
        design_dynamic(fs, dvf_compensator(1e4, TAU, N, m=2), Q, R, steps=1)


def test_controller_arrays():
    K = jnp.ones((N, 2, 2))
    out = controller_arrays(pof_compensator(K, TAU), K=K)
    assert set(out) == {"Ac", "Bc", "Cc", "Dc", "tau", "K"}
    assert out["Ac"].shape == (N, 2, 2) and out["Dc"].shape == (N, 2, 2) and out["tau"] == TAU
