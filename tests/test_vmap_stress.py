"""Stress tests of ``jit(vmap(value_and_grad(...)))`` on XLA's CPU runtime, and of
:mod:`jaxplat.runtime.xla` (the stress tests are marked slow).

Each run is a fresh Python process (the pool size is fixed when JAX's CPU backend
starts) watched with a wall-clock limit.  A run that has not finished by then is a
*hang* if its CPU time stops advancing (a deadlock sleeps at 0 % CPU), and *slow*
otherwise; either way the process is killed.  Mechanism and numbers:
``docs/batching.md``.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="hang detection and pool-size checks read /proc")

#: The program under test: FE-size assembly (scatter-add + dense congruence), a
#: Cholesky-reduced eigh of K phi = lambda M phi, a modal discrete model, dlyap and an
#: LU solve, differentiated and vmapped over 8 samples, called 3 times.
STRESS = r"""
import sys
import jax
jax.config.update("jax_enable_x64", True)
if sys.argv[1] == "fixed":
    from jaxplat.runtime import xla as xla_runtime
    st = xla_runtime.configure()
    assert st.effective, st
import jax.numpy as jnp
from jaxplat.kernels.linalg import dlyap, generalized_eigh_lowest

NDOF, NMODE, DT, ZETA, CALLS = 80, 6, 1e-4, 0.02, int(sys.argv[2])
T = jnp.eye(NDOF) + 0.02 * jax.random.normal(jax.random.PRNGKey(1), (NDOF, NDOF))
ELEM = jnp.stack([jnp.arange(NDOF - 1), jnp.arange(1, NDOF)], axis=1)  # (E, 2) node pairs

def assemble(p):
    ke = jax.vmap(lambda s: s * jnp.array([[1.0, -1.0], [-1.0, 1.0]]))(p)  # (E, 2, 2)
    rows = jnp.repeat(ELEM, 2, axis=1).reshape(-1)
    cols = jnp.tile(ELEM, (1, 2)).reshape(-1)
    k = jnp.zeros((NDOF, NDOF)).at[rows, cols].add(ke.reshape(-1))
    k = k.at[0, 0].add(p[0])  # grounded end
    m = jnp.diag(jnp.linspace(1.0, 2.0, NDOF))
    return T.T @ k @ T, T.T @ m @ T

def objective(p):
    k, m = assemble(p)
    lam, phi = generalized_eigh_lowest(k, m)
    w = jnp.sqrt(lam[:NMODE])
    r = jnp.exp(-ZETA * w * DT)
    c, s = r * jnp.cos(w * DT), r * jnp.sin(w * DT)
    blocks = jnp.stack([jnp.stack([c, s], -1), jnp.stack([-s, c], -1)], -2)  # (NMODE, 2, 2)
    a = jax.scipy.linalg.block_diag(*[blocks[i] for i in range(NMODE)])
    b = jnp.zeros((2 * NMODE,)).at[1::2].set(phi[-1, :NMODE] * DT)
    x = dlyap(a, jnp.outer(b, b))
    static = jnp.linalg.solve(k, jnp.ones(NDOF))
    return jnp.trace(x) * 1e6 + jnp.sum(static)

f = jax.jit(jax.vmap(jax.value_and_grad(objective)))
p = 1e4 * (1.0 + 0.1 * jax.random.uniform(jax.random.PRNGKey(2), (8, NDOF - 1)))
for i in range(CALLS):
    v, g = f(p * (1.0 + 0.01 * i))
    jax.block_until_ready((v, g))
    assert bool(jnp.all(jnp.isfinite(v))) and bool(jnp.all(jnp.isfinite(g)))
print("ok", flush=True)
"""

#: Minimal reproduction: 4 independent elementwise -> LU chains, differentiated and
#: vmapped over 8 matrices of 48 x 48 (``batch * n^3 = 8.8e5 >= 2e5`` flop, so
#: jaxlib 0.10 splits each batched ``getrf`` over the pool); 100 calls.
MINIMAL = r"""
import sys
import jax
jax.config.update("jax_enable_x64", True)
if sys.argv[1] == "fixed":
    from jaxplat.runtime import xla as xla_runtime
    assert xla_runtime.configure().effective
import jax.numpy as jnp

n = 48
def f(x):
    out = 0.0
    for j in range(4):
        a = jnp.sin(x * (j + 1)) @ x.T + n * jnp.eye(n)
        out = out + jnp.sum(jnp.linalg.solve(a, x))
    return out

g = jax.jit(jax.vmap(jax.value_and_grad(f)))
x = jax.random.normal(jax.random.PRNGKey(0), (8, n, n))
for i in range(100):
    jax.block_until_ready(g(x + i))
print("ok", flush=True)
"""


#: configure() before the backend starts, then a computation: the pool has 1 thread.
CONFIGURE_EARLY = r"""
import warnings
warnings.simplefilter("error")
import jax
from jaxplat.runtime import xla as xla_runtime
assert xla_runtime.intra_op_threads() is None  # backend not started by the imports
from importlib.metadata import version
v = tuple(int(x) for x in version("jaxlib").split(".")[:3])
affected = xla_runtime.FAN_OUT_JAXLIB[0] <= v < xla_runtime.FAN_OUT_JAXLIB[1]
assert xla_runtime.deadlock_possible() == affected  # the test's env gives a pool of 2 threads
st = xla_runtime.configure()
assert not xla_runtime.deadlock_possible()
assert st.effective and st.env_value == "1" and st.running_threads is None, st
import jax.numpy as jnp
jnp.ones(3).block_until_ready()
assert xla_runtime.intra_op_threads() == 1, xla_runtime.intra_op_threads()
assert not xla_runtime.deadlock_possible()
print("ok")
"""

#: configure() after the backend started with 2 threads: warns, reports, changes nothing.
CONFIGURE_LATE = r"""
import warnings
import jax
from jaxplat.runtime import xla as xla_runtime
jax.devices()
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    st = xla_runtime.configure()
assert not st.effective and st.running_threads == 2, st
from importlib.metadata import version
v = tuple(int(x) for x in version("jaxlib").split(".")[:3])
affected = xla_runtime.FAN_OUT_JAXLIB[0] <= v < xla_runtime.FAN_OUT_JAXLIB[1]
assert xla_runtime.deadlock_possible() == affected
assert any(issubclass(x.category, RuntimeWarning) and "can deadlock" in str(x.message) for x in w), w
print("ok")
"""

#: a user's PJRT_NPROC is kept (with a warning) unless override=True; bad values raise.
CONFIGURE_ENV = r"""
import os, warnings
from jaxplat.runtime import xla as xla_runtime
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    st = xla_runtime.configure()
assert not st.effective and os.environ["PJRT_NPROC"] == "3" and len(w) == 1, (st, w)
st = xla_runtime.configure(override=True)
assert st.effective and os.environ["PJRT_NPROC"] == "1"
for bad in (0, -1, 1.5, True, "1"):
    try:
        xla_runtime.configure(bad)
    except xla_runtime.XlaRuntimeError as e:
        assert "threads" in str(e) and repr(bad) in str(e)
    else:
        raise AssertionError(bad)
print("ok")
"""


#: configure(cpu_devices=...) before the backend starts: that many CPU devices, a pool thread each.
CONFIGURE_DEVICES = r"""
import os, warnings
warnings.simplefilter("error")
import jax
from jaxplat.runtime import xla as xla_runtime
from importlib.metadata import version
v = tuple(int(x) for x in version("jaxlib").split(".")[:3])
affected = xla_runtime.FAN_OUT_JAXLIB[0] <= v < xla_runtime.FAN_OUT_JAXLIB[1]
for bad in (0, -2, 1.5, True, "all", "2"):
    try:
        xla_runtime.configure(cpu_devices=bad)
    except xla_runtime.XlaRuntimeError as e:
        assert "cpu_devices" in str(e) and repr(bad) in str(e), e
    else:
        raise AssertionError(bad)
assert xla_runtime.cpu_device_count("cores") == len(os.sched_getaffinity(0)) == xla_runtime.cpu_cores()
st = xla_runtime.configure(cpu_devices=3)
assert st.effective and st.cpu_devices == 3 and st.env_value == "1", st
assert xla_runtime.deadlock_possible() == affected  # not started yet: a pool thread per device
assert len(jax.devices()) == 3 and xla_runtime.intra_op_threads() == 3, xla_runtime.intra_op_threads()
rec = xla_runtime.runtime_record()
assert rec["devices"] == rec["local_devices"] == 3 and rec["xla_pool_threads"] == 3 and rec["pjrt_nproc"] == "1"
assert rec["cpu_cores"] == len(os.sched_getaffinity(0)) and rec["processes"] == 1, rec
assert xla_runtime.configure(cpu_devices=3).effective  # idempotent once running
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    st = xla_runtime.configure(cpu_devices=1)
assert not st.effective and st.cpu_devices == 3 and len(w) == 1 and "asked for 1" in str(w[0].message), (st, w)
print("ok")
"""

#: "cores" gives one device per core; a device count the user forced through XLA_FLAGS is kept.
CONFIGURE_CORES = r"""
import os, sys
import jax
from jaxplat.runtime import xla as xla_runtime
forced = os.environ.get("XLA_FLAGS", "")
st = xla_runtime.configure(cpu_devices="cores")
want = 5 if forced else len(os.sched_getaffinity(0))
assert st.cpu_devices == want and len(jax.devices()) == want, (st, jax.devices())
print("ok")
"""


@pytest.mark.parametrize("script, env", [(CONFIGURE_EARLY, {"NPROC": "2"}),  # PJRT_NPROC wins over NPROC
                                         (CONFIGURE_LATE, {"PJRT_NPROC": "2"}),
                                         (CONFIGURE_ENV, {"PJRT_NPROC": "3"}),
                                         (CONFIGURE_DEVICES, {}),
                                         (CONFIGURE_CORES, {}),
                                         (CONFIGURE_CORES, {"XLA_FLAGS": "--xla_force_host_platform_device_count=5"})],
                         ids=["early", "late", "user_env", "devices", "cores", "user_devices"])
def test_configure(script, env):
    status, detail, _ = run_watched(script, "fixed", timeout=120, env_extra=env)
    assert status == "ok", detail


def _cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_watched(script, mode, timeout, env_extra=None, quiet_s=5.0, calls=20):
    """Run ``script`` in a fresh interpreter; returns ``(status, detail, wall_s)``.

    ``status`` is ``"ok"``, ``"error"`` (non-zero exit), ``"hang"`` (alive at
    ``timeout`` and CPU time advanced by less than 0.05 s over ``quiet_s``) or
    ``"slow"`` (alive and still computing).  The process is always gone on return.
    """
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC")}
    env.update({"PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"})
    env.update(env_extra or {})
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", script, mode, str(calls)], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
        wall = time.monotonic() - t0
        if proc.returncode == 0 and out.strip().endswith("ok"):
            return "ok", "", wall
        return "error", out[-2000:], wall
    except subprocess.TimeoutExpired:
        c0 = _cpu_seconds(proc.pid)
        time.sleep(quiet_s)
        c1 = _cpu_seconds(proc.pid)
        status = "hang" if c1 - c0 < 0.05 else "slow"
        return status, f"cpu {c0:.2f} s -> {c1:.2f} s over {quiet_s:g} s", time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.slow
def test_fixed_stress_never_hangs():
    """With xla_runtime.configure(): 20 fresh processes of the stress program, zero hangs."""
    results = [run_watched(STRESS, "fixed", timeout=180) for _ in range(20)]
    bad = [r for r in results if r[0] != "ok"]
    walls = sorted(r[2] for r in results)
    print(f"stress fixed: {len(results) - len(bad)}/20 ok, wall {walls[0]:.1f}..{walls[-1]:.1f} s")
    assert not bad, bad


@pytest.mark.slow
def test_fixed_minimal_never_hangs():
    results = [run_watched(MINIMAL, "fixed", timeout=120) for _ in range(5)]
    assert all(r[0] == "ok" for r in results), results


@pytest.mark.slow
def test_unfixed_two_thread_pool_hangs():
    """Control: the same minimal program with a 2-thread pool deadlocks, every time.

    ``PJRT_NPROC=2`` pins the pool to the size this machine's default gives, so the
    control does not depend on the host's core count.
    """
    results = [run_watched(MINIMAL, "unfixed", timeout=45, env_extra={"PJRT_NPROC": "2"})
               for _ in range(3)]
    assert all(r[0] == "hang" for r in results), results
