"""Joint design optimisation (jaxplat.optim, jaxplat.app.studies.optimize): parameters, model, constraints, gradients, loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat import optim as opt
from jaxplat.app.studies.optimize import problem_from_config
from jaxplat.control.pof import dvf_gains
from jaxplat.design import paper_design
from jaxplat.runtime import process as runtime

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def small():
    """A cheap problem: 6-mode design model, decay constraint on the 6-mode loop only."""
    prob, limits = problem_from_config({"experiment": {"kind": "optimize"},
                                        "optimize": {"n_modes": 6, "stability_modes": 6, "objective": "rwa"}})
    K0 = dvf_gains(prob.N, 8, 8, 30.0)
    return prob, limits, K0


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("mode", ["symmetric", "free"])
def test_to_design_reproduces_start_and_respects_bounds(mode):
    d = paper_design()
    K = dvf_gains(4, 8, 8, 30.0)
    p = opt.init_params(d, K, mode=mode)
    d2 = opt.to_design(p, d)
    np.testing.assert_allclose(d2.sections.width, d.sections.width, rtol=1e-12)
    np.testing.assert_allclose(d2.sections.thickness, d.sections.thickness, rtol=1e-12)
    np.testing.assert_allclose(d2.geometry.vertical_lengths, d.geometry.vertical_lengths, rtol=1e-12)
    np.testing.assert_allclose(d2.geometry.radius, d.geometry.radius, rtol=1e-12)
    np.testing.assert_allclose(d2.piezo.thickness, d.piezo.thickness, rtol=1e-12)
    # full coverage is moved 0.1 % of the box inside (a sigmoid never reaches 0 or 1)
    np.testing.assert_allclose(d2.piezo.start, 0.0005, rtol=1e-9)
    assert np.all(np.asarray(d2.piezo.start + d2.piezo.extent) < 1.0)
    np.testing.assert_allclose(opt.gains_of(p), K, rtol=1e-14)
    if mode == "symmetric":
        assert p.width_v.shape == (1,) and p.vertical_lengths.shape == (3,) and p.piezo_start.shape == (2,)
    else:
        assert p.width_v.shape == (12,) and p.vertical_lengths.shape == (4, 3) and p.piezo_start.shape == (8,)
    # any unconstrained value maps inside the box
    b = p.bounds
    for big in (-40.0, 40.0):
        q = jax.tree_util.tree_map(lambda x, big=big: jnp.full_like(x, big), p)
        dq = opt.to_design(q, d)
        w = np.asarray(dq.sections.width)
        assert np.all(w >= b.width[0]) and np.all(w <= b.width[1])
        s, e = np.asarray(dq.piezo.start), np.asarray(dq.piezo.extent)
        assert np.all(s >= 0) and np.all(s + e <= 1.0 + 1e-12)
        assert np.all(np.asarray(dq.geometry.horizontal_lengths) <= b.horizontal_length[1])


def test_config_keys_registered():
    from jaxplat.app import config

    assert config.schema_for("optimize")["controller.voltage_limit"].default == 50.0
    assert "optimize.objective" not in config.schema_for("paper")
    cfg = config.load_config("optimize")
    # the old spelling of the voltage limit still works and means controller.voltage_limit
    old = config.apply_overrides(cfg, ["optimize.voltage_limit=40"])
    assert config.get(old, "controller.voltage_limit") == 40
    assert config.get(cfg, "experiment.kind") == "optimize"
    assert config.get(cfg, "optimize.objective") == "base"
    with pytest.raises(config.ConfigError, match="optimize.objective"):
        config.apply_overrides(cfg, ["optimize.objective=nonsense"])


# ----------------------------------------------------------------------------- model and constraints
@pytest.mark.slow
def test_design_model_equals_reduced_plant():
    from jaxplat.control.response import steady_state_covariance
    from jaxplat.plant.statespace import reduced_plant

    d = paper_design()
    m = jax.jit(lambda d: opt.design_model(d, 14))(d)
    red = reduced_plant(d, f_max_hz=2000.0)
    assert red.plant.n_states == 28
    K = dvf_gains(4, 8, 8, 3.0)
    W = 5e-4 * jnp.eye(3)
    a = steady_state_covariance(m.plant, K, 1.2731449751433237e-4, W, m.Cz_base)
    b = steady_state_covariance(red.plant, K, 1.2731449751433237e-4, W, red.Cz_base)
    np.testing.assert_allclose(a.sensor_rms, b.sensor_rms, rtol=1e-8)
    np.testing.assert_allclose(a.output_rms, b.output_rms, rtol=1e-8)
    np.testing.assert_allclose(np.sqrt(m.omega2[:6]) / (2 * np.pi), red.omega[:6] / (2 * np.pi), rtol=1e-10)


def _stiff_verticals():
    """Paper geometry with (nearly) rigid vertical segments and (nearly) massless, compliant PZT.

    Euler-Bernoulli: the hand solution below neglects shear (Timoshenko adds 2.4 % here, L/h = 11).
    """
    d = paper_design(beam_theory="euler_bernoulli")
    v = np.array([e - 1 for e in (1, 2, 3, 4, 9, 10, 11, 12, 17, 18, 19, 20)])
    w = d.sections.width.at[v].set(0.06)
    t = d.sections.thickness.at[v].set(0.06)
    pzt = dataclasses.replace(d.pzt, E=jnp.asarray(1e-3), G=jnp.asarray(1e-3), rho=jnp.asarray(1e-3))
    return dataclasses.replace(d, sections=dataclasses.replace(d.sections, width=w, thickness=t), pzt=pzt)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_static_response_vs_folded_guided_beam():
    """Vertical load on four folded beams whose vertical segments are rigid.

    Each folded beam is two horizontal segments (length L, out and back) between a
    guided end (the RWA, no rotation by symmetry) and a clamp.  The lever arm of the
    load goes 0 -> L -> 0 along the strip, so compatibility gives the guiding moment
    P L / 2, |M| = P L / 2 at every segment end, sigma = M / (b h^2 / 6) = 3 P L / (b h^2),
    and the unit-load method the deflection P L^3 / (6 E I) per folded beam
    (P = F / 4): delta = F L^3 / (24 E I).
    """
    d = _stiff_verticals()
    F = 1000.0
    st = jax.jit(lambda d: opt.static_response(d, F, opt.design_model(d, 6)))(d)
    E, b, h, L = 73.1e9, 0.02, 0.005, 0.055
    I = b * h**3 / 12
    delta = F * L**3 / (24 * E * I)
    np.testing.assert_allclose(st["displacement"][2, 2], delta, rtol=2e-3)  # load along +z
    np.testing.assert_allclose(st["deflection"][2], delta, rtol=2e-3)
    sigma = 3 * (F / 4) * L / (b * h**2)
    horiz = np.array([e - 1 for e in (5, 6, 7, 8, 13, 14, 15, 16)])
    s = np.asarray(st["stress"])[2][horiz]  # both ends of every horizontal segment
    # smoothed |.| adds at most 3 x 0.1 MPa
    np.testing.assert_allclose(s, sigma, rtol=3e-3, atol=4e5)


def test_static_response_paper_design_symmetry_and_mass():
    d = paper_design()
    st = jax.jit(lambda d: opt.static_response(d, 1961.33, opt.design_model(d, 6)))(d)
    defl = np.asarray(st["deflection"])
    np.testing.assert_allclose(defl[0], defl[1], rtol=1e-9)  # x and y load cases by symmetry
    assert 5e-4 < defl[2] < 1e-3 and 5e-4 < defl[0] < 1e-3  # 0.85 mm vertical, 0.73 mm lateral at 20 g
    mass = float(opt.platform_mass(d))
    vl = np.asarray(d.geometry.vertical_lengths)[0]  # top, middle, bottom (calibrated, docs/model.md)
    lv = float(vl.sum())
    hand = 2790 * 0.02 * 0.005 * 4 * (lv + 2 * 0.055) + 7800 * 2 * 0.02 * 0.001 * 8 * 0.055
    np.testing.assert_allclose(mass, hand, rtol=1e-9)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_constraints_at_paper_design(small):
    prob, limits, K0 = small
    J, g, aux = opt.evaluate_jit(prob.base, K0, prob, limits)
    rep = opt.constraint_report(aux, limits, prob.tau, 50e6, prob.stab_orders)
    assert set(opt.CONSTRAINT_NAMES) <= set(rep)
    for name in opt.CONSTRAINT_NAMES:
        r = rep[name]
        assert r["satisfied"], (name, r)
        assert set(r) >= {"value", "limit", "satisfied"}
    # smooth aggregates are conservative: g >= exact normalised value
    ex = rep["actuator_voltage_3sigma"]["value"] / 50.0 - 1.0
    assert float(g[0]) >= ex - 1e-12
    f1 = rep["first_frequency"]["value"]
    np.testing.assert_allclose(f1, 46.01, rtol=1e-3)
    assert float(aux["f1_soft"]) <= f1 and float(aux["f1_soft"]) >= f1 - 0.5 * np.log(6) - 1e-9
    np.testing.assert_allclose(rep["platform_mass"]["limit"], 1.1 * prob.mass_paper, rtol=1e-12)
    np.testing.assert_allclose(rep["decay_rate"]["spectral_radius_limit"], np.exp(-5.0 * prob.tau), rtol=1e-12)


@pytest.mark.slow
def test_objective_uses_the_paper_runs_band_limited_disturbance(small):
    """The optimiser's sensor RMS and voltages are the paper run's (Butterworth-shaped force).

    A held white force is flat to 1/(2 Delta) = 15.7 kHz and over-weights the local piezo-beam
    modes; the paper run evaluates with the shaping filter, and so must the optimiser.
    """
    from jaxplat.paper import evaluate_controller, paper_problem

    prob, limits, K0 = small
    pp = paper_problem(paper_design())
    assert (pp.tau, pp.N) == (prob.tau, prob.N)
    np.testing.assert_allclose(np.asarray(pp.W), np.asarray(prob.W), rtol=1e-15)
    ev = evaluate_controller(pp, K0)
    _, _, aux = opt.evaluate_jit(paper_design(), K0, prob, limits)  # 6-mode design model
    np.testing.assert_allclose(np.asarray(aux["sensor_rms"]), ev["sensor_rms_closed"], rtol=1e-8)
    np.testing.assert_allclose(np.max(np.asarray(aux["actuator_peak"])), max(ev["actuator_peak_3sigma"]), rtol=1e-8)
    np.testing.assert_allclose(prob.ref["sensors"], ev["sensor_rms_open"], rtol=1e-8)
    # without the filter the same loop reads differently (so the test can fail)
    red = opt.design_model(paper_design(), 6)
    white = opt.shaped_covariance(red.plant, K0, prob.tau, prob.W, red.Cz_rwa[:3], None)
    assert abs(float(white.sensor_rms[0]) / ev["sensor_rms_closed"][0] - 1.0) > 1e-3


# ----------------------------------------------------------------------------- gradients
@pytest.mark.slow
def test_merit_gradient_vs_central_differences(small):
    """Directional derivatives of the whole merit (objective + AL terms) in free mode at the
    symmetric start (repeated pairs split by the perturbation), Richardson central differences."""
    prob, limits, K0 = small
    p = opt.init_params(prob.base, K0, mode="free")
    lam = jnp.asarray([0.1, 0.0, 0.2, 0.3, 0.0, 0.1, 0.05])
    mu = jnp.asarray(10.0)

    def f(q):
        return opt.merit(q, lam, mu, prob, limits)[0]

    fj = jax.jit(f)
    val, grad = jax.jit(jax.value_and_grad(f))(p)
    assert np.isfinite(float(val))
    leaves = jax.tree_util.tree_leaves(grad)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves), "NaN/inf gradient at the symmetric start"
    assert float(grad.gain_scale) == 0.0
    rng = np.random.default_rng(1)
    for _ in range(3):
        v = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.standard_normal(np.shape(x))), p)
        # gain_scale is the fixed normalisation of the gains, not a design variable (its
        # gradient is zero by construction): hold it fixed
        v = v.replace(gain_scale=jnp.zeros_like(v.gain_scale))
        ad = sum(float(jnp.sum(a * b)) for a, b in zip(jax.tree_util.tree_leaves(grad),
                                                           jax.tree_util.tree_leaves(v), strict=True))

        def at(t, v=v):
            return float(fj(jax.tree_util.tree_map(lambda x, y: x + t * y, p, v)))

        h = 1e-3
        d1 = (at(h) - at(-h)) / (2 * h)
        d2 = (at(h / 2) - at(-h / 2)) / h
        fd = (4 * d2 - d1) / 3
        assert abs(ad - fd) <= 1e-5 * abs(fd) + 1e-9, (ad, fd)


@pytest.mark.slow
def test_gradient_check_reports_small_error(small):
    prob, limits, K0 = small
    d = paper_design()
    # a non-symmetric, partially covered design so that nothing sits on a kink
    d = dataclasses.replace(d, piezo=dataclasses.replace(d.piezo, start=d.piezo.start + 0.1,
                                                         extent=d.piezo.extent - 0.3))
    res = opt.gradient_check(prob, limits, d, K0 * 1.3, quiet=True)
    # every design leaf (107 before the Timoshenko shear coefficients (20), the electrode
    # split and the modal damping ratio were added) and every gain (4 x 8 x 8)
    n_design = sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(d))
    assert n_design == 107 + 20 + 2 and res["n_entries"] == n_design + 256
    assert res["max_rel_error"] < 1e-5, res["normwise_rel_error"]
    assert res["max_rel_error_entrywise_resolved"] < 1e-4


@pytest.mark.slow
# ----------------------------------------------------------------------------- the loop
def test_short_optimisation_decreases_objective_and_stays_feasible(small, tmp_path):
    from jaxplat import io

    prob, limits, K0 = small
    p0 = opt.init_params(prob.base, K0)
    res = opt.optimize(prob, limits, p0, steps=24, outer=2, learning_rate=0.03, gain_lr=2.0, lbfgs_steps=0,
                       quiet=True)
    J0, g0, _ = opt.evaluate_jit(res.design0, res.K0, prob, limits)
    J1, g1, aux = opt.evaluate_jit(res.design, res.K, prob, limits)
    assert float(J1) < 0.9 * float(J0)
    assert float(np.max(np.asarray(g0))) <= 0.0
    rep = opt.constraint_report(aux, limits, prob.tau)
    assert all(r["satisfied"] for r in rep.values()), rep
    assert len(res.history["objective"]) == 24
    # design.json round trip of the optimised design
    path = io.save_design(res.design, tmp_path / "design.json")
    back = io.load_design(path)
    for a, b in zip(jax.tree_util.tree_leaves(res.design), jax.tree_util.tree_leaves(back), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    J2, _, _ = opt.evaluate_jit(back, res.K, prob, limits)
    assert float(J2) == float(J1)


def test_progress_bar_quiet(capsys):
    bar = runtime.Progress(3, "optimize", enabled=False)
    bar.update(1, "x", force=True)
    bar.close()
    assert capsys.readouterr().err == ""
    bar = runtime.Progress(3, "optimize")
    bar.update(3, "obj -3 dB", force=True)
    bar.close()
    err = capsys.readouterr().err
    assert "3/3" in err and "obj -3 dB" in err


@pytest.mark.slow
def test_run_optimize_end_to_end(tmp_path):
    import json

    from jaxplat import io
    from jaxplat.app import config
    from jaxplat.app.studies import runner

    cfg = config.apply_overrides(config.load_config("optimize"), [
        "optimize.steps=12", "optimize.outer=2", "optimize.gradient_check=false",
        "optimize.paper_reference=false", "output.plots=true"])
    s = runner("optimize")(config.resolved_config(cfg), tmp_path, quiet=True)
    for f in ("summary.json", "design.json", "model.json", "plant.npz", "plant_full.npz", "controller.npz",
              "history.png", "frf_rwa_before_after.png", "frf_base_before_after.png", "transmissibility.png",
              "geometry_before_after.png"):
        assert (tmp_path / f).exists(), f
    s2 = json.loads((tmp_path / "summary.json").read_text())
    assert len(s2["attenuation_db_final"]) == 8 and len(s2["attenuation_db_initial"]) == 8
    assert s["objective_final"] <= s["objective_initial"]
    assert {"value", "limit", "satisfied"} <= set(s2["constraints"]["actuator_voltage_3sigma"])
    io.load_design(tmp_path / "design.json")


def test_both_problems_implement_the_declared_protocol_and_others_are_refused():
    from jaxplat.optim.problem import OptimisationProblem, Problem
    from jaxplat.optim.robust import RobustProblem
    from jaxplat.optim.solver import check_problem, optimize

    for cls in (Problem, RobustProblem):
        assert callable(cls.evaluate_params) and callable(cls.at_step) and isinstance(cls.constraint_names, tuple)
    prob = Problem(base=paper_design(), paper=paper_design(), W=jnp.eye(3))
    assert isinstance(prob, OptimisationProblem) and check_problem(prob) is prob and prob.at_step(3) is prob

    class NotAProblem:
        base = paper_design()

    with pytest.raises(TypeError, match="NotAProblem is no optimisation problem: it lacks constraint_names, "
                                        "evaluate_params, at_step"):
        optimize(NotAProblem(), None, None)


def test_one_mapping_from_the_configuration_covers_every_setting_of_the_nominal_problem():
    import inspect

    from jaxplat.app.config import schema_for
    from jaxplat.app.studies.optimize import PROBLEM_KEYS

    sig = inspect.signature(opt.make_problem).parameters
    # launch_lock is read from launch.lock ("auto": the study's own default), the rest one key each
    assert {k for k, p in sig.items() if p.kind is p.KEYWORD_ONLY and p.default is p.empty} == \
        set(PROBLEM_KEYS) | {"launch_lock"}
    assert all(key in schema_for("optimize") for key in PROBLEM_KEYS.values())


def test_launch_lock_takes_the_launch_load_off_the_flexures():
    """With ``launch.lock`` the flexures carry no launch load: zero deflection and stress, the
    three launch constraints at their constant -1 (and so without gradient); unlocked, the
    paper design's 20 g deflection is the known 0.85 mm.  ``auto`` is false for optimize, true
    for robust."""
    from jaxplat.app.studies.common import launch_lock
    from jaxplat.optim.model import design_model
    from jaxplat.optim.problem import design_constraints

    assert opt.launch_load(10.0, 20.0, False) == pytest.approx(10.0 * 20.0 * 9.80665, rel=1e-15)
    assert opt.launch_load(10.0, 20.0, True) == 0.0
    for v, auto, want in (("auto", False, False), ("auto", True, True), (True, False, True), (False, True, False)):
        assert launch_lock({"experiment": {"kind": "optimize"}, "launch": {"lock": v}}, auto) is want
    assert launch_lock({"experiment": {"kind": "optimize"}}, False) is False  # default "auto"
    d = paper_design()
    model = design_model(d, 6)
    lim = opt.Limits(voltage=50.0, field=3e5, deflection=1e-3, stress=276e6, pzt_stress=50e6, mass=10.0,
                     f1_min=40.0, decay_min=5.0)
    kw = dict(ks=100.0, f_soft=0.5)
    g_free, aux_free = design_constraints(d, opt.launch_load(d.rwa.mass, 20.0, False), model, lim, **kw)
    g_lock, aux_lock = design_constraints(d, opt.launch_load(d.rwa.mass, 20.0, True), model, lim, **kw)
    assert float(np.max(aux_free["deflection"])) == pytest.approx(0.846e-3, rel=2e-3)
    assert float(np.max(aux_free["pzt_stress"])) > 50e6  # the paper design breaks the PZT limit unlocked
    assert float(np.max(np.abs(aux_lock["deflection"]))) == 0.0
    for k in ("stress", "pzt_stress"):  # zero up to the smoothing of |x| (sqrt(x^2 + (0.1 MPa)^2))
        assert float(np.max(aux_lock[k])) < 0.5e6, k
    for k in ("static_deflection", "beam_stress", "pzt_layer_stress"):
        # the KS aggregate of (near) zeros: about ln(n) / ks - 1, whatever the design
        assert float(g_lock[k]) < -0.9 and float(g_free[k]) > float(g_lock[k]) + 0.1, k
    for k in ("platform_mass", "first_frequency"):  # the rest does not depend on the lock
        assert float(g_lock[k]) == float(g_free[k])
    # and their gradient is finite: at zero load every displacement is 0, where the magnitude's sqrt
    # had an infinite derivative (a NaN gradient stopped every robust co-design with the lock)
    import jax

    def total(dd):
        g, _ = design_constraints(dd, 0.0, design_model(dd, 6), lim, **kw)
        return sum(g[k] for k in ("static_deflection", "beam_stress", "pzt_layer_stress"))

    grads = jax.tree_util.tree_leaves(jax.grad(total)(d))
    assert grads and all(bool(np.all(np.isfinite(np.asarray(x)))) for x in grads)
