"""Tests of jaxplat.design: the Design PyTree, paper_design and validate_design."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_trees_allclose

from jaxplat.design import (
    HORIZONTAL_BEAMS,
    N_ELEMENTS,
    PIEZO_BEAMS,
    Design,
    paper_design,
    validate_design,
)
from jaxplat.structure import constraints, frame, modal


def test_paper_design_is_a_pytree_of_arrays():
    d = paper_design()
    leaves, treedef = jax.tree_util.tree_flatten(d)
    assert len(leaves) == 25  # 3 + 4 (materials) + 5 + 3 + 5 + 2 + 3
    for x in leaves:
        assert isinstance(x, jax.Array)
        assert x.dtype == jnp.float64
    d2 = jax.tree_util.tree_unflatten(treedef, leaves)
    assert isinstance(d2, Design)
    assert_trees_allclose(d2, d, rtol=0)
    assert d2.n_sub == d.n_sub and d2.piezo.beams == d.piezo.beams
    # tree_map keeps the type and the static metadata
    d3 = jax.tree_util.tree_map(lambda x: 2 * x, d)
    assert isinstance(d3, Design) and d3.piezo.beams == PIEZO_BEAMS
    np.testing.assert_allclose(d3.rwa.mass, 20.0)
    # paper values (Tables 1-2) and documented defaults
    assert float(d.aluminium.E) == 73.1e9 and float(d.pzt.d31) == 320e-12
    assert float(d.rwa.mass) == 10.0
    np.testing.assert_allclose(d.rwa.inertia, [0.04, 0.04, 0.08])
    np.testing.assert_allclose(d.sections.thickness, np.full(N_ELEMENTS, 0.005))
    np.testing.assert_allclose(d.geometry.horizontal_lengths, 0.055)
    np.testing.assert_allclose(d.piezo.thickness, 0.001)
    assert validate_design(d) is d


def test_n_sub_and_piezo_beams_are_static():
    d1, d2 = paper_design(1), paper_design(2)
    l1, t1 = jax.tree_util.tree_flatten(d1)
    l2, t2 = jax.tree_util.tree_flatten(d2)
    assert t1 != t2  # n_sub lives in the treedef ...
    assert len(l1) == len(l2)  # ... not among the leaves
    assert all(not isinstance(x, int) for x in l1)
    traces = []

    @jax.jit
    def f(design):
        traces.append(design.n_sub)
        return design.geometry.radius.sum() * design.n_sub

    assert float(f(d1)) == pytest.approx(float(d1.geometry.radius.sum()))
    assert float(f(d2)) == pytest.approx(2 * float(d2.geometry.radius.sum()))
    f(d1.replace(rwa=dataclasses.replace(d1.rwa, mass=jnp.asarray(11.0, jnp.float64))))  # no retrace
    assert traces == [1, 2]
    assert frame.mesh(d2.n_sub).n_elements == 2 * N_ELEMENTS


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (9 s on the 2-core machine)
def test_dtype_argument():
    d32 = paper_design(dtype=jnp.float32)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(d32))
    d64 = paper_design(dtype=jnp.float64)
    assert all(x.dtype == jnp.float64 for x in jax.tree_util.tree_leaves(d64))
    assert_trees_allclose(jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), d32), d64,
                          rtol=1e-7)
    validate_design(d32)
    # the assembly follows the leaves' dtype
    with warnings.catch_warnings():  # float32 designs stay float32 (see the test below)
        warnings.simplefilter("ignore", FutureWarning)
        K32, M32 = jax.jit(frame.assemble)(d32)
    K64, M64 = jax.jit(frame.assemble)(d64)
    assert K32.dtype == M32.dtype == jnp.float32
    np.testing.assert_allclose(K32, K64, rtol=0, atol=1e-5 * float(jnp.abs(K64).max()))
    np.testing.assert_allclose(M32, M64, rtol=0, atol=1e-5 * float(jnp.abs(M64).max()))


@pytest.mark.slow
def test_float32_design_stays_float32_in_element_data():
    d32 = paper_design(dtype=jnp.float32)
    data = frame.element_data(d32)
    assert data["a"].dtype == jnp.float32 and data["b"].dtype == jnp.float32
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        frame.assemble(d32)


def test_overrides():
    d = paper_design(radius=0.06, vertical_lengths=(0.01, 0.005, 0.012))
    np.testing.assert_allclose(d.geometry.radius, 0.06)
    np.testing.assert_allclose(d.geometry.vertical_lengths[:, 2], 0.012)
    with pytest.raises(ValueError, match="unknown override.*'radiu'"):
        paper_design(radiu=0.06)


# ------------------------------------------------------------------- validate_design


def _with(d, path, value):
    """A copy of d with the leaf at 'part.name' replaced."""
    part, name = path.split(".")
    return d.replace(**{part: dataclasses.replace(getattr(d, part), **{name: value})})


def _invalid_designs():
    d = paper_design()
    th = np.asarray(d.sections.thickness).copy()
    th[3] = -0.005
    w = np.asarray(d.sections.width).copy()
    w[7] = 0.0
    r = np.asarray(d.geometry.radius).copy()
    r[2] = np.nan
    st = np.asarray(d.piezo.start).copy()
    st[1] = 0.3
    ex = np.asarray(d.piezo.extent).copy()
    ex[1] = 0.9
    beams3 = (3,) + PIEZO_BEAMS[1:]
    beams21 = PIEZO_BEAMS[:-1] + (21,)
    return [
        ("negative thickness", _with(d, "sections.thickness", jnp.asarray(th)),
         r"sections\.thickness must be > 0.*-0\.005"),
        ("zero width", _with(d, "sections.width", jnp.asarray(w)),
         r"sections\.width must be > 0.*0\.0"),
        ("NaN radius", _with(d, "geometry.radius", jnp.asarray(r)),
         r"geometry\.radius must be finite.*nan"),
        ("piezo on vertical beam 3", d.replace(piezo=dataclasses.replace(d.piezo, beams=beams3)),
         r"piezo\.beams: beam 3 .*not a horizontal"),
        ("piezo on beam 21", d.replace(piezo=dataclasses.replace(d.piezo, beams=beams21)),
         r"piezo\.beams: beam 21 does not exist"),
        ("repeated piezo beam",
         d.replace(piezo=dataclasses.replace(d.piezo, beams=(5,) + PIEZO_BEAMS[:-1])),
         r"piezo\.beams: repeated beam"),
        ("patch beyond the beam end",
         _with(_with(d, "piezo.start", jnp.asarray(st)), "piezo.extent", jnp.asarray(ex)),
         r"piezo: start \+ extent must be <= 1.*1\.2"),
        ("negative patch start", _with(d, "piezo.start", jnp.full(8, -0.1)),
         r"piezo\.start must be >= 0.*-0\.1"),
        ("wrong shape", _with(d, "geometry.radius", jnp.full(3, 0.05)),
         r"geometry\.radius must have shape \(4,\), got \(3,\)"),
        ("wrong shape 2-D", _with(d, "geometry.vertical_lengths", jnp.full((4, 2), 0.01)),
         r"geometry\.vertical_lengths must have shape \(4, 3\), got \(4, 2\)"),
        ("n_sub = 0", paper_design(n_sub=0), r"n_sub must be an integer in 1..64, got 0"),
        ("negative RWA mass", _with(d, "rwa.mass", jnp.asarray(-10.0)),
         r"rwa\.mass must be > 0.*-10\.0"),
        ("infinite E", _with(d, "aluminium.E", jnp.asarray(np.inf)),
         r"aluminium\.E must be finite"),
        ("negative damping", _with(d, "damping.stiffness_coef", jnp.asarray(-1e-4)),
         r"damping\.stiffness_coef must be >= 0"),
    ]


INVALID = _invalid_designs()


@pytest.mark.parametrize("case", INVALID, ids=[c[0] for c in INVALID])
def test_validate_design_names_parameter_and_value(case):
    _, design, pattern = case
    with pytest.raises(ValueError, match=pattern):
        validate_design(design)


@pytest.mark.parametrize("case", INVALID, ids=[c[0] for c in INVALID])
def test_modes_rejects_invalid_designs(case):
    _, design, pattern = case
    with pytest.raises(ValueError, match=pattern):
        modal.modes(design)
    with pytest.raises(ValueError, match=pattern):
        constraints.constrained_matrices(design)


def test_valid_variants_pass():
    d = paper_design()
    validate_design(_with(d, "piezo.start", jnp.full(8, 0.25)).replace(
        piezo=dataclasses.replace(d.piezo, start=jnp.full(8, 0.25), extent=jnp.full(8, 0.75))))
    validate_design(d.replace(piezo=dataclasses.replace(
        d.piezo, beams=HORIZONTAL_BEAMS[:3], thickness=jnp.full(3, 1e-3),
        start=jnp.zeros(3), extent=jnp.ones(3))))
    validate_design(paper_design(n_sub=3))


def test_value_checks_are_skipped_under_tracing():
    """Inside jit the value checks cannot run; the static (topology, shape) checks still do."""
    d = paper_design()
    bad = _with(d, "rwa.mass", jnp.asarray(-1.0))
    out = jax.jit(lambda x: validate_design(x).rwa.mass)(bad)
    assert float(out) == -1.0
    with pytest.raises(ValueError, match=r"geometry\.radius must have shape"):
        jax.jit(lambda x: validate_design(x).rwa.mass)(_with(d, "geometry.radius", jnp.ones(3)))


def test_structure_without_supports_is_rejected():
    msh = frame.mesh(1)
    with pytest.raises(ValueError, match="supports"):
        constraints.constraint_map(msh, clamped=())
    with pytest.raises(ValueError, match=r"rigid_links\.slaves: node 30 does not exist"):
        constraints.constraint_map(msh, slaves=(2, 3, 4, 30))
    with pytest.raises(ValueError, match="master node 2 is also a slave"):
        constraints.constraint_map(msh, master=2)
