"""Reduced modal state space (Eq. 39-47)."""

import jax
import numpy as np
import pytest

from jaxplat.design import paper_design
from jaxplat.plant.statespace import reduced_plant
from jaxplat.structure.modal import modes
from jaxplat.structure.piezo import actuator_matrix, sensor_matrix


def test_shapes_and_structure():
    d = paper_design()
    r = reduced_plant(d)
    p = r.plant
    assert p.A.shape == (12, 12) and p.B.shape == (12, 8) and p.C.shape == (8, 12) and p.E.shape == (12, 3)
    A = np.asarray(p.A)
    np.testing.assert_array_equal(A[:6, :6], 0)
    np.testing.assert_array_equal(A[:6, 6:], np.eye(6))
    w2 = np.asarray(r.omega) ** 2
    np.testing.assert_allclose(np.diag(A[6:, :6]), -w2, rtol=1e-14)
    # the damping the paper's A4 shows: 2 zeta omega = 0.0002 omega^2
    np.testing.assert_allclose(np.diag(A[6:, 6:]), -2e-4 * w2, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(p.B)[:6], 0)
    np.testing.assert_array_equal(np.asarray(p.C)[:, :6], 0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_matrices_against_direct_projection():
    d = paper_design()
    r = reduced_plant(d)
    m = modes(d, 6)
    h = np.asarray(actuator_matrix(d, m.T))
    P = np.asarray(sensor_matrix(d, m.T))
    phi = np.asarray(r.phi)
    np.testing.assert_allclose(phi.T @ np.asarray(m.M) @ phi, np.eye(6), atol=1e-10)
    np.testing.assert_allclose(np.asarray(r.plant.B)[6:], phi.T @ h, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(r.plant.C)[:, 6:], P.T @ phi, rtol=1e-12)
    # disturbance: unit forces at node 1 along x, y, z
    np.testing.assert_allclose(np.asarray(r.plant.E)[6:], phi[:3].T, rtol=1e-12)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (15 s on the 2-core machine)
def test_transfer_function_invariant_to_pair_basis():
    """G(s) = C (sI - A)^-1 E of the 12-state model does not depend on the basis inside a pair."""
    d = paper_design()
    r = reduced_plant(d)
    phi = np.asarray(r.phi)
    c, s = np.cos(0.7), np.sin(0.7)
    Rm = np.eye(6)
    Rm[np.ix_([0, 1], [0, 1])] = [[c, -s], [s, c]]
    Rm[np.ix_([4, 5], [4, 5])] = [[c, s], [-s, c]]
    phi2 = phi @ Rm
    m = modes(d, 6)
    h = np.asarray(actuator_matrix(d, m.T))
    P = np.asarray(sensor_matrix(d, m.T))
    w = np.asarray(r.omega).copy()
    w[0:2] = w[0:2].mean()  # exactly degenerate pairs (numerically they split by ~1e-9)
    w[4:6] = w[4:6].mean()
    zeta = 1e-4 * w
    for f in (30.0, 46.0, 120.0, 250.0):
        jw = 2j * np.pi * f
        g = np.diag(1.0 / (jw**2 + 2 * zeta * w * jw + w**2))
        G1 = jw * (P.T @ phi) @ g @ (phi.T @ h)
        G2 = jw * (P.T @ phi2) @ g @ (phi2.T @ h)
        np.testing.assert_allclose(G1, G2, rtol=1e-9, atol=1e-12 * np.abs(G1).max())


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (10 s on the 2-core machine)
def test_paper_pair_combination_gives_8_states():
    d = paper_design()
    rc = reduced_plant(d, combine=True)
    r = reduced_plant(d)
    assert rc.plant.A.shape == (8, 8) and rc.plant.B.shape == (8, 8)
    w_all = np.asarray(r.omega)
    np.testing.assert_allclose(np.asarray(rc.omega), w_all[[0, 2, 3, 4]], rtol=1e-8)  # pairs split ~1e-9


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_full_order_plant_keeps_every_mode_below_2khz():
    d = paper_design()
    rf = reduced_plant(d, f_max_hz=2000.0)
    f = np.asarray(rf.omega) / (2 * np.pi)
    assert f.max() < 2000.0 and rf.n_modes > 6
    all_f = np.asarray(modes(d).frequencies_hz)
    assert all_f[rf.n_modes] >= 2000.0
    np.testing.assert_allclose(f[:6], np.asarray(reduced_plant(d).omega) / (2 * np.pi), rtol=1e-12)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_base_force_balances_static_load():
    """A static force at node 1 is carried entirely by the base: the transmitted force equals it."""
    d = paper_design()
    rf = reduced_plant(d, f_max_hz=1e9)  # all modes: exact static response
    A = np.asarray(rf.plant.A)
    E = np.asarray(rf.plant.E)
    for axis in range(3):
        x = -np.linalg.solve(A, E[:, axis])
        F = np.asarray(rf.Cz_base) @ x
        expect = np.zeros(3)
        expect[axis] = 1.0
        np.testing.assert_allclose(F, expect, atol=1e-8)


@pytest.mark.slow
def test_plant_is_differentiable():
    d = paper_design()

    def f(d):
        p = reduced_plant(d).plant
        return (p.B**2).sum() + (p.C**2).sum() + (p.A[6:, :6] ** 2).sum() * 1e-12

    g = jax.jit(jax.grad(f))(d)
    leaves = jax.tree_util.tree_leaves(g)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)


def test_element_data_is_built_once_per_plant(monkeypatch):
    import jaxplat.structure.constraints as constraints
    import jaxplat.structure.frame as frame
    import jaxplat.structure.piezo as piezo
    from jaxplat.plant.statespace import projected_plant

    calls = []

    def counted(*a, **k):
        calls.append(1)
        return frame.element_data(*a, **k)

    monkeypatch.setattr(constraints, "element_data", counted)
    monkeypatch.setattr(piezo, "element_data", counted)
    # trace the unjitted builder: projected_plant's jit cache holds a trace from any earlier
    # test with the same shapes, and a cached trace calls nothing
    jaxpr = jax.make_jaxpr(lambda d: projected_plant.__wrapped__(d, 6).plant.B)(paper_design())
    assert len(calls) == 1
    assert jaxpr.out_avals[0].shape == (12, 8)
