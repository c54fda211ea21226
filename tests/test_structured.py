"""Tests of the structured multi-model synthesis (jaxplat.control.structured) and its kernel
(jaxplat.kernels.linalg.dlyap_spectral).

Oracles: SciPy's ``solve_discrete_lyapunov`` (Schur based) on a closed loop assembled here
with NumPy (an independent construction of the loop, its extra delay register and its gain
scale), NumPy's ``eigvals``, and central finite differences for every gradient.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxplat.control import design_loops as DL
from jaxplat.control import structured as S
from jaxplat.control.compensator import Compensator, delay_compensator
from jaxplat.errors import DesignError
from jaxplat.kernels.linalg import dlyap, dlyap_spectral


def _stable(rng, n, rho):
    a = rng.standard_normal((n, n))
    return a * (rho / np.max(np.abs(np.linalg.eigvals(a))))


def _fd(f, x, d, h=1e-6):
    return (f(x + h * d) - f(x - h * d)) / (2 * h)


_terms = jax.jit(S.model_terms, static_argnums=2)
_objective = jax.jit(S.objective, static_argnums=2)


# ----------------------------------------------------------------------------- the kernel


def test_dlyap_spectral_matches_scipy_and_numpy():
    rng = np.random.default_rng(0)
    a = _stable(rng, 9, 0.97)
    q = rng.standard_normal((9, 9))
    q = q @ q.T
    x, lm = jax.jit(dlyap_spectral)(a, q)
    ref = scipy.linalg.solve_discrete_lyapunov(a, q)
    assert np.abs(np.asarray(x) - ref).max() <= 1e-11 * np.abs(ref).max()
    np.testing.assert_allclose(np.sort(np.asarray(lm)), np.sort(np.log(np.abs(np.linalg.eigvals(a)))), atol=1e-12)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (6 s on the 2-core machine)
def test_dlyap_spectral_gradient_against_finite_differences():
    rng = np.random.default_rng(1)
    n = 7
    a = _stable(rng, n, 0.9)
    q = rng.standard_normal((n, n))
    q = q @ q.T
    w = rng.standard_normal((n, n))

    def f(a, q):
        x, lm = dlyap_spectral(a, q)
        return jnp.sum(w * x) + jnp.sum(lm**2)  # symmetric in the eigenvalues: no ordering issue

    ga, gq = jax.grad(f, (0, 1))(a, q)
    da, dq = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    ad = float(jnp.sum(ga * da) + jnp.sum(gq * dq))
    fd = float((f(a + 1e-6 * da, q + 1e-6 * dq) - f(a - 1e-6 * da, q - 1e-6 * dq)) / 2e-6)
    assert abs(ad - fd) <= 1e-6 * abs(fd)


@pytest.mark.slow(reason="compiles the doubling fallback and its adjoint (about 8 s)")
def test_dlyap_spectral_falls_back_to_doubling_on_a_defective_matrix():
    # a Jordan block: the eigenvector matrix is singular, the eigen solution meaningless
    a = np.array([[0.6, 1.0, 0.0], [0.0, 0.6, 1.0], [0.0, 0.0, 0.6]])
    q = np.eye(3)
    x, _ = dlyap_spectral(a, q)
    ref = scipy.linalg.solve_discrete_lyapunov(a, q)
    np.testing.assert_allclose(np.asarray(x), ref, rtol=1e-10)
    g = jax.grad(lambda a: jnp.sum(dlyap_spectral(a, q)[0]))(a)
    g_ref = jax.grad(lambda a: jnp.sum(dlyap(a, q)))(a)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-8)


def test_dlyap_spectral_is_nan_for_an_unstable_matrix():
    x, _ = dlyap_spectral(np.diag([1.2, 0.5]), np.eye(2))
    assert np.all(np.isnan(np.asarray(x)))


# ----------------------------------------------------------------------------- a small plant

P_, M_, N_ = 2, 2, 6  # sensors, actuators, plant states


def _loop(rng, rho=0.9):
    r = P_ + 6
    qd = rng.standard_normal((N_, 2))
    return DL.DesignLoop(phi=jnp.asarray(_stable(rng, N_, rho)), gam=jnp.asarray(rng.standard_normal((N_, M_))),
                        qd=jnp.asarray(qd @ qd.T), c=jnp.asarray(rng.standard_normal((P_, N_))),
                        cz=jnp.asarray(rng.standard_normal((r, N_))), dzu=jnp.asarray(0.1 * rng.standard_normal((r, M_))),
                        z_open=jnp.ones(r), delta=jnp.asarray(1e-3))


def _params(rng, nc=3):
    return S.StructuredParams(Ac=jnp.asarray(_stable(rng, nc, 0.5)), Bc=jnp.asarray(0.05 * rng.standard_normal((nc, P_))),
                              Cc=jnp.asarray(0.02 * rng.standard_normal((M_, nc))),
                              Dc=jnp.asarray(0.005 * rng.standard_normal((M_, P_))))


def _numpy_loop(lp, pr, scale, steps):
    """The closed loop assembled independently: plant, compensator, ``steps`` register stages."""
    phi, gam, c, cz, dzu = (np.asarray(x) for x in (lp.phi, lp.gam, lp.c, lp.cz, lp.dzu))
    ac, bc = np.asarray(pr.Ac), np.asarray(pr.Bc)
    cc, dc = scale * np.asarray(pr.Cc), scale * np.asarray(pr.Dc)
    n, nc, m = phi.shape[0], ac.shape[0], cc.shape[0]
    nt = n + nc + m * steps
    a = np.zeros((nt, nt))
    a[:n, :n], a[n:n + nc, :n], a[n:n + nc, n:n + nc] = phi, bc @ c, ac
    v = np.zeros((m, nt))  # the compensator's output v = Cc xc + Dc y
    v[:, :n], v[:, n:n + nc] = dc @ c, cc
    if steps:
        a[n + nc:n + nc + m] = v  # first register stage <- v
        for k in range(1, steps):
            a[n + nc + k * m:n + nc + (k + 1) * m, n + nc + (k - 1) * m:n + nc + k * m] = np.eye(m)
        out = np.zeros((m, nt))
        out[:, nt - m:] = np.eye(m)
    else:
        out = v
    a[:n] += gam @ out
    q = np.zeros((nt, nt))
    q[:n, :n] = np.asarray(lp.qd)
    x = scipy.linalg.solve_discrete_lyapunov(a, q)
    gz = np.concatenate([cz, np.zeros((cz.shape[0], nt - n))], axis=1) + dzu @ out
    return np.diag(gz @ x @ gz.T), np.diag(out @ x @ out.T), a


@pytest.mark.parametrize("scale, steps", [(1.0, 0), (2.0, 1),
                                          pytest.param(0.5, 3, marks=pytest.mark.slow(reason="a third register case"))])
def test_loop_terms_against_an_independent_scipy_loop(scale, steps):
    rng = np.random.default_rng(2)
    lp, pr = _loop(rng), _params(rng)
    vz, vu, sigma = jax.jit(S.loop_terms, static_argnums=3)(lp, pr, scale, steps)
    vz_ref, vu_ref, a = _numpy_loop(lp, pr, scale, steps)
    np.testing.assert_allclose(np.asarray(vz), vz_ref, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(vu), vu_ref, rtol=1e-9, atol=1e-15)
    sig_ref = -np.log(np.maximum(np.abs(np.linalg.eigvals(a)), np.finfo(float).tiny)) / 1e-3
    np.testing.assert_allclose(np.sort(np.minimum(np.asarray(sigma), 1e5)), np.sort(np.minimum(sig_ref, 1e5)),
                               rtol=1e-9)


def _settings(**kw):
    base = dict(steps=4, max_seconds=60.0, scales=(0.5, 2.0), extra_delay=1, decay_floor=30.0, barrier_decay=200.0,
                barrier_weight=0.05, v_limit=1.0, form="register")
    base.update(kw)
    return S.StructuredSettings(**base)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (12 s on the 2-core machine)
def test_one_loop_cost_gradient_against_finite_differences():
    rng = np.random.default_rng(9)
    lp, pr = _loop(rng), _params(rng)
    st = _settings()

    def f(p):
        vz, vu, sigma = S.loop_terms(lp, p, 1.5, 1)
        return S.loop_cost(vz, vu, lp.z_open, st) + S.decay_barrier(sigma, st)

    g = jax.jit(jax.grad(f))(pr)
    d = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.standard_normal(x.shape)), pr)
    ad = sum(float(jnp.sum(a * b)) for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(d),
                                                    strict=True))
    fj = jax.jit(lambda h: f(jax.tree_util.tree_map(lambda x, y: x + h * y, pr, d)))
    fd = (float(fj(1e-6)) - float(fj(-1e-6))) / 2e-6
    assert float(S.decay_barrier(S.loop_terms(lp, pr, 1.5, 1)[2], st)) > 0
    assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1e-3)


@pytest.mark.slow(reason="compiles the whole model set's objective and gradient (about 15-30 s)")
def test_objective_gradient_against_finite_differences_with_the_barrier_active():
    rng = np.random.default_rng(3)
    loops = DL.stack_loops([_loop(rng), _loop(np.random.default_rng(4))])
    pr = _params(rng)
    st = _settings(voltage_weight=0.0, decay_floor=5.0)
    t0 = _terms(pr, loops, st)
    j0 = {"J": t0["J"], "J_delay": t0["J_delay"]}
    val, aux = _objective(pr, loops, st, j0)
    assert np.isfinite(float(val)) and float(aux["barrier"]) > 0  # the barrier is in the test
    # at the start every normalised cost is 1: the nominal, 2 x 3 - 1 scaled and 2 delayed models
    assert float(val) == pytest.approx(1.0 + st.model_weight * 7 + st.barrier_weight * float(aux["barrier"]), rel=1e-12)
    g = jax.jit(jax.grad(lambda p: S.objective(p, loops, st, j0)[0]))(pr)
    d = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.standard_normal(x.shape)), pr)
    ad = sum(float(jnp.sum(a * b)) for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(d),
                                                    strict=True))

    def f(h):
        return float(_objective(jax.tree_util.tree_map(lambda x, y: x + h * y, pr, d), loops, st, j0)[0])

    fd = (f(1e-6) - f(-1e-6)) / 2e-6
    assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1e-3)


@pytest.mark.slow(reason="compiles the model set's objective (about 10 s)")
def test_objective_is_infinite_below_the_decay_floor():
    rng = np.random.default_rng(5)
    loops = DL.stack_loops([_loop(rng)])
    pr = _params(rng)
    st = _settings(decay_floor=1e4, barrier_decay=2e4)  # every loop decays slower than that
    t0 = _terms(pr, loops, st)
    val, aux = _objective(pr, loops, st, {"J": t0["J"], "J_delay": t0["J_delay"]})
    assert float(val) == np.inf and float(aux["decay_min"]) < 1e4


@pytest.mark.slow(reason="compiles the L-BFGS step (about 30 s)")
def test_synthesize_lowers_the_objective_and_keeps_every_model_above_the_floor():
    rng = np.random.default_rng(6)
    loops = DL.stack_loops([_loop(rng)])
    pr = _params(rng)
    st = _settings(steps=8)
    res = S.synthesize(pr, loops, st)
    assert res["result"]["J_nom"] < res["start"]["J_nom"]
    assert res["check_decay_min"] > st.decay_floor and res["checked_iteration"] >= 1
    t = _terms(res["params"], loops, st)
    sig = np.concatenate([np.ravel(t["sigma"]), np.ravel(t["sigma_delay"])])
    assert sig.min() > st.decay_floor and len(res["history"]["value"]) == res["iterations"]


@pytest.mark.slow(reason="compiles the phase I and the L-BFGS step (about 40 s)")
def test_a_start_below_the_floor_on_a_platform_goes_through_phase_one():
    """A second platform on which the start decays slower than the floor (a scattered platform the
    start does not hold): phase I brings every model above it, then the synthesis runs."""
    rng = np.random.default_rng(6)
    good = _loop(rng)
    slow = dataclasses.replace(good, phi=good.phi * (0.98 / float(np.max(np.abs(np.linalg.eigvals(np.asarray(good.phi)))))))
    loops = DL.stack_loops([good, slow])
    pr = _params(rng)
    st = _settings(steps=40)
    t0 = _terms(pr, loops, st)
    assert float(np.min(np.ravel(t0["sigma"]))) < st.decay_floor  # not admissible as it is
    with pytest.raises(DesignError, match="not admissible"):
        S.synthesize(pr, loops, dataclasses.replace(st, steps=0))  # no budget for phase I: refused, as before
    res = S.synthesize(pr, loops, st)
    p1 = res["phase1"]
    assert p1 is not None and p1["start"]["decay_min"] < st.decay_floor < p1["result"]["decay_min"]
    t = _terms(res["params"], loops, st)
    sig = np.concatenate([np.ravel(t["sigma"]), np.ravel(t["sigma_delay"])])
    assert sig.min() > st.decay_floor and res["check_decay_min"] > st.decay_floor
    v, dmin = S.feasibility(res["params"], loops, st)
    assert float(dmin) == pytest.approx(min(sig.min(), res["check_decay_min"]), rel=1e-9)


def _tf(comp, z):
    """Transfer matrix ``Dc + Cc (z I - Ac)^-1 Bc`` of the first copy of ``comp`` at ``z``."""
    ac, bc, cc, dc = (np.asarray(x[0]) for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))
    return dc + cc @ np.linalg.solve(z * np.eye(ac.shape[0]) - ac, bc)


@pytest.mark.parametrize("delay", [1, 2])
def test_the_proper_form_runs_what_its_undelayed_equivalent_runs_delayed(delay):
    """A proper compensator (Dc = 0, ``delay - 1`` register steps) and ``to_compensator``'s
    undelayed equivalent behind the full ``delay`` register give the same loop (variances to
    1e-10; the equivalent adds only poles at 0), and ``running_compensator`` is the minimal
    realisation of that delayed equivalent (same transfer matrix, ``nc + m (delay - 1)`` states)."""
    rng = np.random.default_rng(11)
    lp, pr = _loop(rng), _params(rng)
    pr = dataclasses.replace(pr, Dc=jnp.zeros_like(pr.Dc))
    N, tau = 2, 2e-3
    eq = S.to_compensator(pr, N, tau, "proper")
    eq_params = S.params_from_compensator(eq, "register")
    for scale in (1.0, 1.7):
        vz, vu, sig = S.loop_terms(lp, pr, scale, delay - 1)
        vz2, vu2, sig2 = S.loop_terms(lp, eq_params, scale, delay)
        np.testing.assert_allclose(np.asarray(vz), np.asarray(vz2), rtol=1e-10)
        np.testing.assert_allclose(np.asarray(vu), np.asarray(vu2), rtol=1e-10)
        s1, s2 = np.sort(np.asarray(sig)), np.sort(np.asarray(sig2))
        np.testing.assert_allclose(s1, s2[:s1.size], rtol=1e-8)
        assert s2.size == s1.size + M_ and s2[s1.size:].min() > 3e4  # |lambda| < 1e-13: the poles at 0
    run = S.running_compensator(pr, N, tau, delay, "proper")
    full = delay_compensator(eq, delay)
    m = pr.Cc.shape[0]
    assert run.n_states == pr.Ac.shape[0] + m * (delay - 1) and full.n_states == run.n_states + m
    assert float(np.max(np.abs(np.asarray(run.Dc)))) == 0.0
    for z in (np.exp(0.3j), np.exp(2.1j), 0.7 + 0.2j):
        np.testing.assert_allclose(_tf(run, z), _tf(full, z), rtol=1e-10, atol=1e-14)


def test_the_proper_start_is_the_delayed_start():
    """``params_from_compensator(comp, "proper")`` is ``comp`` one step late: its transfer matrix
    is ``z^-1 K(z)`` and back through ``to_compensator`` it is ``K(z)`` again."""
    rng = np.random.default_rng(12)
    pr = _params(rng)
    comp = S.to_compensator(pr, 2, 1e-3)
    pp = S.params_from_compensator(comp, "proper")
    assert float(np.max(np.abs(np.asarray(pp.Dc)))) == 0.0 and pp.Ac.shape[0] == pr.Ac.shape[0] + M_
    back = S.to_compensator(pp, 2, 1e-3, "proper")
    for z in (np.exp(0.4j), 1.3 + 0.1j):
        np.testing.assert_allclose(_tf(S.to_compensator(pp, 2, 1e-3), z), _tf(comp, z) / z, rtol=1e-10)
        np.testing.assert_allclose(_tf(back, z), _tf(comp, z), rtol=1e-10)
    with pytest.raises(DesignError, match="form"):
        S.params_from_compensator(comp, "delayed")
    with pytest.raises(DesignError, match="delay must be >= 1"):
        S.StructuredSettings(form="proper", delay=0)


def test_check_decay_is_the_slowest_eigenvalue_of_the_loops_at_the_check_scales():
    rng = np.random.default_rng(13)
    lps = [_loop(rng), _loop(np.random.default_rng(14))]
    pr = _params(rng)
    st = _settings(check_scales=(0.8, 1.5))
    got = float(S.check_decay(pr, DL.stack_loops(lps), st))
    want = min(float(np.min(-np.log(np.abs(np.linalg.eigvals(_numpy_loop(lp, pr, k, 1)[2]))))) / 1e-3
               for lp in lps for k in (0.8, 1.5))
    assert got == pytest.approx(want, rel=1e-10)
    assert float(S.check_decay(pr, DL.stack_loops(lps), _settings(check_scales=()))) == np.inf
    with pytest.raises(DesignError):
        _settings(check_every=0)


@pytest.mark.slow(reason="compiles the L-BFGS step (about 30 s)")
def test_synthesize_in_the_proper_form_keeps_dc_zero():
    rng = np.random.default_rng(6)
    loops = DL.stack_loops([_loop(rng)])
    pr = S.params_from_compensator(S.to_compensator(_params(rng), 1, 1e-3), "proper")
    st = _settings(steps=8, form="proper")
    res = S.synthesize(pr, loops, st)
    assert res["result"]["J_nom"] < res["start"]["J_nom"]
    assert float(np.max(np.abs(np.asarray(res["params"].Dc)))) == 0.0
    with pytest.raises(DesignError, match="Dc = 0"):
        S.synthesize(_params(rng), loops, st)


def test_params_and_compensator_round_trip():
    rng = np.random.default_rng(7)
    nc, N = 3, 4
    ac, bc, cc, dc = (rng.standard_normal(s) for s in ((nc, nc), (nc, P_), (M_, nc), (M_, P_)))
    rep = lambda x: jnp.broadcast_to(jnp.asarray(x), (N,) + x.shape)  # noqa: E731
    comp = Compensator(Ac=rep(ac), Bc=rep(bc), Cc=rep(cc), Dc=rep(dc), tau=jnp.asarray(1e-3))
    got = S.to_compensator(S.params_from_compensator(comp), N, comp.tau)
    for f in ("Ac", "Bc", "Cc", "Dc"):
        np.testing.assert_array_equal(np.asarray(getattr(got, f)), np.asarray(getattr(comp, f)))
    periodic = dataclasses.replace(comp, Ac=comp.Ac.at[1].add(1.0))
    with pytest.raises(DesignError):
        S.params_from_compensator(periodic)


def test_settings_are_checked_and_the_study_defaults_are_the_library_defaults():
    with pytest.raises(DesignError):
        S.StructuredSettings(decay_floor=3.0, barrier_decay=2.0)
    with pytest.raises(DesignError):
        S.StructuredSettings(scales=(0.5, -1.0))
    from jaxplat.app.studies.fields import CONTROLLERS

    d = S.StructuredSettings()
    f = {k.removeprefix("controllers.structured_"): v.default for k, v in CONTROLLERS.items()
         if k.startswith("controllers.structured_")}
    assert f["steps"] == d.steps and f["seconds"] == d.max_seconds and tuple(f["scales"]) == d.scales
    assert f["extra_delay"] == d.extra_delay and f["model_weight"] == d.model_weight
    assert f["form"] == d.form and f["smooth_max_p"] == d.smooth_max_p and f["barrier_decay"] == d.barrier_decay
    assert {fl.name for fl in dataclasses.fields(d)} >= {"steps", "max_seconds", "scales", "extra_delay"}


def test_truncate_loop_keeps_the_most_significant_modes_and_the_filter_states():
    rng = np.random.default_rng(8)
    r = 3  # states [q (3); qdot (3)] then 2 filter states
    n = 2 * r + 2
    phi = np.zeros((n, n))
    for i, w in enumerate((0.2, 0.5, 1.0)):
        blk = 0.99 * np.array([[np.cos(w), np.sin(w)], [-np.sin(w), np.cos(w)]])
        phi[np.ix_([i, r + i], [i, r + i])] = blk
    phi[2 * r:, 2 * r:] = 0.5 * np.eye(2)
    gam = rng.standard_normal((n, M_))
    gam[[1, r + 1]] *= 1e-3
    lp = DL.DesignLoop(phi=jnp.asarray(phi), gam=jnp.asarray(gam), qd=jnp.asarray(np.eye(n) * 1e-6),
                      c=jnp.asarray(rng.standard_normal((P_, n))), cz=jnp.asarray(rng.standard_normal((P_ + 6, n))),
                      dzu=jnp.zeros((P_ + 6, M_)), z_open=jnp.ones(P_ + 6), delta=jnp.asarray(1e-3))
    tl, kept = DL.truncate_loop(lp, r, 2)
    assert list(kept) == [0, 2] and tl.phi.shape == (6, 6)
    np.testing.assert_array_equal(np.asarray(tl.phi)[4:, 4:], 0.5 * np.eye(2))


def test_disk_margin_of_one_loop_against_python_control():
    control = pytest.importorskip("control")
    from jaxplat.control.synthesis import disk_margin_of_loop

    dt = 1e-3
    a_p = np.array([[1.0, dt], [-0.4 * dt * 1e3, 1.0 - 0.02]])  # a lightly damped discrete mode
    b_p, c_p = np.array([[0.0], [dt]]), np.array([[30.0, 5.0]])
    a_k, b_k, c_k, d_k = np.array([[0.6]]), np.array([[1.0]]), np.array([[-0.5]]), np.array([[-0.2]])
    freqs = np.linspace(0.5, 0.49 / dt, 1000)
    mine = disk_margin_of_loop(a_p, b_p, c_p, a_k, b_k, c_k, d_k, dt, freqs)
    P = control.ss(a_p, b_p, c_p, 0, dt)
    K = control.ss(a_k, b_k, c_k, d_k, dt)
    assert np.all(np.abs(np.linalg.eigvals(control.feedback(P, K, sign=1).A)) < 1)  # the loop is stable
    dm, dgm, dpm = control.disk_margins(-K * P, 2 * np.pi * freqs, skew=0.0, returnall=True)
    np.testing.assert_allclose(mine["alpha_per_frequency"], dm, rtol=1e-9)
    assert mine["alpha"] == pytest.approx(float(np.min(dm)), rel=1e-9)
    assert mine["phase_margin_deg"] == pytest.approx(float(np.min(dpm)), rel=1e-6)
