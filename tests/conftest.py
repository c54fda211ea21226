"""Shared test fixtures.  Tests run in float64 (the library never switches it on itself)."""

import os
import shutil
import tempfile

import jax
import numpy as np
import pytest

from jaxplat.runtime import xla as xla_runtime

jax.config.update("jax_enable_x64", True)

# One JAX compilation cache per test session, shared by the pytest-xdist workers (they
# inherit the variable from the controller, which creates the directory): a program that
# several test modules compile (the paper plant, the realistic loop) is compiled once.
# Set JAXPLAT_TEST_JAX_CACHE to keep a cache between sessions; "off" disables it (and the
# command line's own cache, jaxplat.runtime.cache, of the console scripts the tests start).
_CACHE_ENV = "JAXPLAT_TEST_JAX_CACHE"
_OWN_CACHE = None
if _CACHE_ENV not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="jaxplat-test-jax-cache-")
    os.environ[_CACHE_ENV] = _OWN_CACHE
if os.environ[_CACHE_ENV] != "off":
    # the console scripts the tests start keep theirs there too, never in the user's cache
    os.environ.setdefault("JAXPLAT_CACHE_DIR", os.path.join(os.environ[_CACHE_ENV], "cli"))
    jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
else:
    os.environ["JAXPLAT_NO_CACHE"] = "1"


def pytest_unconfigure(config):
    # the process that created the session's cache removes it (the controller under xdist)
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
# what every entry point does before JAX's CPU backend starts: a one-thread XLA pool, so
# vmapped LAPACK calls cannot deadlock (docs/batching.md)
xla_runtime.configure()


def assert_trees_allclose(a, b, rtol=1e-7, atol=0.0):
    """The one helper for comparing PyTrees leaf by leaf (structure must match)."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb, f"tree structures differ: {ta} vs {tb}"
    for i, (x, y) in enumerate(zip(la, lb, strict=True)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol,
                                   err_msg=f"leaf {i}")


def paper_dvf_problem(beam_theory: str = "timoshenko"):
    """The paper design's 6-mode plant, the paper run's sampling and a gentle DVF gain.

    ``K_l = -g I`` with ``g = 0.5 / ||C Gamma_tau||`` (stable).  Returns a dict with
    ``red`` (ReducedModel), ``tau``, ``N``, ``sys`` (sampled system) and ``K``.  A plain
    function (not only a fixture) so that subprocess scripts can import it.
    """
    import jax.numpy as jnp

    from jaxplat.control.pof import dvf_gains
    from jaxplat.control.sampling import sample
    from jaxplat.control.sampling_rule import choose_tau_N
    from jaxplat.design import paper_design
    from jaxplat.plant.statespace import reduced_plant

    red = reduced_plant(paper_design(beam_theory=beam_theory), 6)
    tau, N = choose_tau_N(red.plant, samples_per_period=40.0)
    s = sample(red.plant, tau, N)
    g = 0.5 / float(jnp.linalg.norm(red.plant.C @ s.Gamma_tau, ord=2))
    return dict(red=red, tau=tau, N=N, sys=s, K=dvf_gains(N, 8, 8, g))


@pytest.fixture(scope="session")
def paper_dvf():
    """:func:`paper_dvf_problem`, computed once per test session."""
    return paper_dvf_problem()


@pytest.fixture
def toy_plant():
    """A small lightly damped modal plant shaped like the platform's.

    3 modes (46, 76, 198 Hz), 2 collocated-ish actuators/sensors (sensors on
    modal velocities as in Eq. 47), 2 disturbance forces.  Entries are scaled
    like the platform's (B ~ 1e-4 per volt, E ~ 0.3 per newton, C ~ 1e2).
    """
    from jaxplat.plant.statespace import modal_plant

    omega = 2 * np.pi * np.array([46.0, 76.0, 198.0])
    zeta = np.array([0.002, 0.003, 0.006])
    b = 1e-4 * np.array([[2.0, -3.0], [7.7, 7.7], [1.0, -17.0]])
    c = 1e2 * b.T / 1e-4 * 0.5
    e = 0.3 * np.array([[1.0, 0.2], [0.1, 1.0], [0.5, -0.4]])
    return modal_plant(omega, zeta, b, c, e)
