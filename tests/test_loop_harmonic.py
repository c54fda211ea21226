"""The realistic loop's harmonic (wheel) response, :func:`jaxplat.control.loop.loop_harmonic`:
against the continuous FRF (open loop) and an exact time simulation with the sinusoid as an
exosystem (SciPy ``expm``, closed loop with a periodic, delayed compensator)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

from jaxplat.control.compensator import Compensator, delay_compensator
from jaxplat.control.controllers import dvf_compensator
from jaxplat.control.loop import loop_harmonic, sample_fast
from jaxplat.design import paper_design
from jaxplat.errors import DesignError
from jaxplat.plant.evalplant import evaluation_plant_from_model, realistic_design
from jaxplat.plant.statespace import reduced_plant, wheel_plant
from jaxplat.rwa import mean_square, zeroth_harmonic

jax.config.update("jax_enable_x64", True)

TAU, N = 1.27e-4, 4


@pytest.fixture(scope="module")
def plant():
    d = realistic_design(paper_design(), 0.005)
    full = reduced_plant(d, f_max_hz=np.inf)
    full = dataclasses.replace(full, plant=wheel_plant(full, d.n_sub))  # forces and torques at node 1
    ev = evaluation_plant_from_model(full, 12, aa_order=2, aa_cut_hz=2000.0)  # 12 modes + static correction
    fs = sample_fast(ev, TAU, N, jnp.zeros((6, 6)), shaped=False, noise="none")
    return ev, fs


def _periodic_comp(rng, nc=3, p=8, m=8, scale=0.02):
    """A small stable N-periodic compensator with memory and feed-through (different per l)."""
    ac = np.stack([0.3 * np.eye(nc) + 0.05 * rng.standard_normal((nc, nc)) for _ in range(N)])
    return Compensator(Ac=jnp.asarray(ac), Bc=jnp.asarray(scale * rng.standard_normal((N, nc, p))),
                       Cc=jnp.asarray(scale * rng.standard_normal((N, m, nc))),
                       Dc=jnp.asarray(-0.5 * np.eye(m)[None] + scale * rng.standard_normal((N, m, p))),
                       tau=jnp.asarray(TAU))


def test_open_loop_zeroth_harmonic_is_the_continuous_frf(plant):
    ev, fs = plant
    freqs = np.array([12.0, 46.0, 46.01, 123.3, 640.0, 3000.0])
    rng = np.random.default_rng(0)
    w = rng.standard_normal((freqs.size, 6)) + 1j * rng.standard_normal((freqs.size, 6))
    z, u = loop_harmonic(ev, fs, dvf_compensator(0.0, TAU, N), freqs, w)
    A, E = np.asarray(ev.plant.A), np.asarray(ev.plant.E)
    Cz, Dzw = np.asarray(ev.Cz), np.asarray(ev.Dzw)
    for i, f in enumerate(freqs):
        om = 2 * np.pi * f
        ref = Cz @ np.linalg.solve(1j * om * np.eye(A.shape[0]) - A, E @ w[i]) + Dzw @ w[i]
        h0 = np.asarray(zeroth_harmonic(z[i:i + 1], freqs[i:i + 1], TAU))[0]
        np.testing.assert_allclose(h0, ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))
        # an LTI loop has no aliased components: every fast instant has the same amplitude
        np.testing.assert_allclose(np.abs(np.asarray(z[i])), np.abs(ref)[None, :].repeat(N, 0), rtol=1e-9,
                                   atol=1e-12 * np.max(np.abs(ref)))
    assert np.all(np.asarray(u) == 0)


def test_closed_loop_matches_an_exact_time_simulation(plant):
    """The loop simulated step by step from the predicted steady state stays on the predicted waveform:
    the sinusoid is an exosystem ``[c; s]' = w [[0, -1], [1, 0]] [c; s]`` of the continuous plant, sampled
    with the plant by one SciPy ``expm`` (u held), so nothing of loop_harmonic's algebra is reused."""
    ev, fs = plant
    rng = np.random.default_rng(1)
    comp = delay_compensator(_periodic_comp(rng), 1)
    f = 97.3
    om = 2 * np.pi * f
    w = rng.standard_normal(6) + 1j * rng.standard_normal(6)
    z, u = (np.asarray(x)[0] for x in loop_harmonic(ev, fs, comp, np.array([f]), w[None, :]))

    A, B, C, E = (np.asarray(x) for x in (ev.plant.A, ev.plant.B, ev.plant.C, ev.plant.E))
    Cz, Dzu, Dzw = np.asarray(ev.Cz), np.asarray(ev.Dzu), np.asarray(ev.Dzw)
    n, m = B.shape
    dt = TAU / N
    big = np.zeros((n + 2 + m, n + 2 + m))
    big[:n, :n], big[:n, n], big[:n, n + 1], big[:n, n + 2:] = A, E @ w.real, -E @ w.imag, B
    big[n, n + 1], big[n + 1, n] = -om, om
    ex = sla.expm(big * dt)
    phi_a, gam_a = ex[:n + 2, :n + 2], ex[:n + 2, n + 2:]
    Ac, Bc, Cc, Dc = (np.asarray(x) for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))
    # the state at the start of a period: a dense solve of the period map (NumPy), with the forcing of
    # one step from the augmented exponential
    nc = Ac.shape[1]
    nt = n + nc
    a_l = []
    for l in range(N):
        top = np.hstack([fs.Phi + fs.Gamma @ Dc[l] @ C, fs.Gamma @ Cc[l]])
        a_l.append(np.vstack([top, np.hstack([Bc[l] @ C, Ac[l]])]))
    # forcing of one step, independently: the exosystem block of the sampled augmented matrix
    # [c; s](0) = [1; 0] gives the input Re(w e^{i w t}), [0; 1] gives Re(i w e^{i w t}): so after one step
    # G w = (first column) - i (second column)
    g = phi_a[:n, n] - 1j * phi_a[:n, n + 1]
    b = np.concatenate([g, np.zeros(nc)])
    s = np.zeros(nt, complex)
    mono = np.eye(nt)
    for l in range(N):
        s = a_l[l] @ s + b * np.exp(1j * om * l * dt)
        mono = a_l[l] @ mono
    x0 = np.linalg.solve(np.exp(1j * om * TAU) * np.eye(nt) - mono, s)
    xk = np.concatenate([x0[:n].real, [1.0, 0.0]])
    xc = x0[n:].real
    err, peak = 0.0, np.max(np.abs(z), axis=0)
    err_u, peak_u = 0.0, np.max(np.abs(u), axis=0)
    for j in range(6 * N):
        k, l = divmod(j, N)
        y = C @ xk[:n]
        uj = Cc[l] @ xc + Dc[l] @ y
        wt = (w * np.exp(1j * om * j * dt)).real
        zj = Cz @ xk[:n] + Dzu @ uj + Dzw @ wt
        pred = (z[l] * np.exp(1j * om * k * TAU)).real
        pred_u = (u[l] * np.exp(1j * om * k * TAU)).real
        err = max(err, float(np.max(np.abs(zj - pred) / peak)))
        err_u = max(err_u, float(np.max(np.abs(uj - pred_u) / peak_u)))
        xk, xc = phi_a @ xk + gam_a @ uj, Ac[l] @ xc + Bc[l] @ y
    assert err < 1e-8 and err_u < 1e-8, (err, err_u)
    # and the mean square over the fast instants is the instants' average
    np.testing.assert_allclose(np.asarray(mean_square(z[None]))[0], 0.5 * np.mean(np.abs(z) ** 2, axis=0))


def test_a_plant_without_the_evaluation_plants_structure_is_refused(plant):
    ev, fs = plant
    pl = dataclasses.replace(ev.plant, A=ev.plant.A.at[0, 1].set(1.0))
    with pytest.raises(DesignError, match="evaluation plant"):
        loop_harmonic(dataclasses.replace(ev, plant=pl), fs, dvf_compensator(0.0, TAU, N), [10.0], np.ones((1, 6)))


def test_every_mode_plant_agrees_with_an_equilibrated_dense_solve():
    """On the evaluation plant with every mode (entries of the monodromy spanning ~1e12 even in the
    sampling's balanced coordinates) the periodic steady state agrees with a dense LU solve of the
    row- and column-equilibrated period map (NumPy), the resolvent with a dense solve."""
    from jaxplat.control.loop import closed_loop_periodic, output_rows
    from jaxplat.realistic import realistic_loop, realistic_plant

    d = realistic_design(paper_design(), 0.005)
    loop = realistic_loop(d, tau=TAU, N=N, W=np.eye(3), f_max_hz=np.inf)
    rp = realistic_plant(d, loop, inputs="wheel")
    ev, fs = rp.ev, rp.fs
    assert ev.plant.E.shape[1] == 6 and ev.n_modes == loop.n_all
    comp = delay_compensator(dvf_compensator(0.3, TAU, N), 1)
    freqs = np.array([46.0, 137.0, 640.0])
    w = np.tile(np.array([-1j, -1.0, 0.0, 0.3j, 0.3, 0.0]), (freqs.size, 1))
    z = np.asarray(loop_harmonic(ev, fs, comp, freqs, w)[0])
    A, E, Phi, sc = (np.asarray(x) for x in (ev.plant.A, ev.plant.E, fs.Phi, fs.scale))
    a_l, mono = (np.asarray(x) for x in closed_loop_periodic(fs, comp))
    gz = np.asarray(output_rows(fs, comp)[2])
    n, nt = A.shape[0], a_l.shape[1]
    dt = TAU / N
    for i, f in enumerate(freqs):
        om = 2 * np.pi * f
        As = A * sc[None, :] / sc[:, None]
        y = (np.exp(1j * om * dt) * np.eye(n) - Phi) @ E @ w[i]
        b = np.concatenate([sc * np.linalg.solve(1j * om * np.eye(n) - As, y / sc), np.zeros(nt - n)])
        s_n = np.zeros(nt, complex)
        for l in range(N):
            s_n = a_l[l] @ s_n + b * np.exp(1j * om * l * dt)
        am = np.exp(1j * om * TAU) * np.eye(nt) - mono
        r = 1 / np.max(np.abs(am), axis=1)
        c = 1 / np.max(np.abs(am * r[:, None]), axis=0)
        x = c * np.linalg.solve(am * r[:, None] * c[None, :], r * s_n)
        ref = []
        for l in range(N):
            ref.append(gz[l] @ x + np.asarray(fs.Dzw) @ w[i] * np.exp(1j * om * l * dt))
            x = a_l[l] @ x + b * np.exp(1j * om * l * dt)
        ref = np.array(ref)
        assert np.max(np.abs(z[i] - ref)) / np.max(np.abs(ref)) < 1e-8, f
