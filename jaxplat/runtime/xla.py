"""XLA CPU runtime settings that keep ``jit(vmap(...))`` from deadlocking (jaxlib 0.10).

The mechanism (measured; ``docs/batching.md``).  jaxlib 0.10's LAPACK custom calls
(``lapack_dgetrf_ffi``, ``dpotrf``, ``dsyevd``, ...) split a batch into chunks when
``batch * cost >= 2e5`` flop and the intra-op thread pool has more than one thread,
schedule the chunks on that same pool and block (``ParallelBatchMap`` ->
``BlockingCounter::Wait``).  XLA's thunk executor runs independent custom calls
concurrently on the pool's threads, so once every pool thread sits in such a wait,
the queued chunks have no thread left to run on: the process hangs at 0 % CPU.
With the default pool (one thread per core, 2 here) the reproduction in
``docs/batching.md`` hangs in 3 of 3 runs; with a pool of 1 thread the kernels run
their batch inline (jaxlib's own rule for ``num_threads <= 1``) and nothing waits.
``--xla_cpu_multi_thread_eigen=false`` does not change the pool and does not help.
jaxlib 0.11.1+ no longer fans out in open-source builds.

:func:`configure` sets the pool size through ``PJRT_NPROC``, the variable XLA's CPU
client reads when it creates its thread pools.  It is a process-wide setting, so
the library never calls it itself: entry points (the CLI) and library users call it
**before JAX's CPU backend starts** -- before the first ``jax.devices()``, array
creation or computation; importing ``jax`` or ``jaxplat`` and ``jax.config.update``
are fine.  Called too late, it cannot take effect; it detects that (Linux: the
pool's ``tf_XLAEigen`` threads already exist) and warns.

``configure(cpu_devices="cores")`` also gives JAX one CPU device per core (before the
backend starts, like the pool size), so that
:func:`jaxplat.runtime.batching.run_batched` shards its samples over every core: the
default of ``jaxplat run montecarlo`` (docs/montecarlo.md).  The pool then has one
thread per device, so ``run_batched`` runs batched LAPACK calls unbatched
(``lax.map``, batch 1) there; a ``jit(vmap(...))`` of its own outside ``run_batched``
is exposed to the deadlock again, which is why ``cpu_devices`` defaults to ``None``
(one device) and the CLI asks for every core only for the Monte Carlo study.

:func:`check_environment` and :func:`start_backend` turn an environment in which JAX
cannot start (an ``XLA_FLAGS`` CPU device count that is not a positive integer,
``JAX_PLATFORMS`` naming a platform without devices here) into one
:class:`~jaxplat.errors.UserError` line; the CLI calls them before a command computes.
"""

from __future__ import annotations

import dataclasses
import os
import warnings

from ..errors import UserError, XlaRuntimeError
from .process import blas_thread_counts

__all__ = ["configure", "intra_op_threads", "deadlock_possible", "RuntimeStatus", "XlaRuntimeError", "POOL_ENV",
           "POOL_THREAD_NAME", "FAN_OUT_JAXLIB", "cpu_cores", "cpu_device_count", "FORCE_DEVICES_FLAG",
           "runtime_record", "check_environment", "start_backend"]

#: Environment variable XLA's CPU client reads for its thread-pool size (before ``NPROC``).
POOL_ENV = "PJRT_NPROC"
#: Thread name (``/proc/<pid>/task/*/comm``) of XLA's CPU intra-op pool workers.
POOL_THREAD_NAME = "tf_XLAEigen"
#: jaxlib versions ``[first, end)`` whose CPU LAPACK kernels fan batches out over the pool
#: and block (0.10.0 introduced ``ParallelBatchMap`` in ``lapack_kernels.cc``; 0.11.1's
#: open-source builds no longer fan out).
FAN_OUT_JAXLIB = ((0, 10, 0), (0, 11, 1))
#: XLA flag that also sets the CPU device count (a user's own choice; :func:`configure` keeps it).
FORCE_DEVICES_FLAG = "--xla_force_host_platform_device_count"


@dataclasses.dataclass(frozen=True)
class RuntimeStatus:
    """What :func:`configure` found and did.

    Attributes:
        requested: pool size asked for.
        env_value: value of ``PJRT_NPROC`` after the call (``None`` if unset).
        running_threads: intra-op threads of an already running CPU backend
            (``None``: not started yet, or not measurable on this OS).
        effective: True when the requested size is (or will be) the pool size:
            the variable was set before the backend started, or the running pool
            already has that size.
        cpu_devices: CPU devices the backend will have (or has) when ``configure``
            was asked for a device count (``None``: not asked; JAX's default, 1).
    """

    requested: int
    env_value: str | None
    running_threads: int | None
    effective: bool
    cpu_devices: int | None = None


def intra_op_threads() -> int | None:
    """Number of threads of XLA's CPU intra-op pool in this process.

    Counted from the thread names in ``/proc/self/task`` (Linux).  Returns ``None``
    when the CPU backend has not started yet (no such threads) or when ``/proc`` is
    not available.  Starts nothing.
    """
    root = "/proc/self/task"
    try:
        tids = os.listdir(root)
    except OSError:
        return None
    count = 0
    for tid in tids:
        try:
            with open(f"{root}/{tid}/comm") as fh:
                count += fh.read().strip() == POOL_THREAD_NAME
        except OSError:  # thread exited while we looked
            continue
    return count or None


def _jaxlib_version():
    try:
        from importlib.metadata import version

        return tuple(int(x) for x in version("jaxlib").split(".")[:3])
    except Exception:  # not installed as a distribution, or a non-numeric version
        return None


def cpu_cores() -> int:
    """Schedulable CPU cores of this process (``sched_getaffinity``, else ``os.cpu_count()``)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _forced_devices() -> int | None:
    """CPU devices asked for by the user: ``XLA_FLAGS`` :data:`FORCE_DEVICES_FLAG`, else ``jax_num_cpu_devices``."""
    for flag in os.environ.get("XLA_FLAGS", "").split():
        if flag.startswith(FORCE_DEVICES_FLAG + "="):
            try:
                return max(int(flag.split("=", 1)[1]), 1)
            except ValueError:
                return None
    import jax

    n = int(jax.config.jax_num_cpu_devices)
    return n if n > 0 else None


def cpu_device_count(spec) -> int:
    """The CPU device count ``spec`` asks for: a positive int, or ``"cores"`` (one per :func:`cpu_cores`).

    Raises:
        XlaRuntimeError: anything else (naming the value).
    """
    if spec == "cores":
        return cpu_cores()
    if isinstance(spec, bool) or not isinstance(spec, int) or spec < 1:
        raise XlaRuntimeError(f"cpu_devices must be a positive int or 'cores'; got {spec!r}")
    return int(spec)


def _configured_pool_size():
    """Pool size the CPU client will use: ``PJRT_NPROC``, else ``NPROC``, else the cores; at
    least one thread per CPU device (the client gives every device one)."""
    size = None
    for name in (POOL_ENV, "NPROC"):
        try:
            size = max(int(os.environ[name]), 1)
            break
        except (KeyError, ValueError):
            continue
    size = cpu_cores() if size is None else size
    return max(size, _forced_devices() or 1)


def deadlock_possible() -> bool:
    """True when ``vmap`` over batched CPU LAPACK calls can deadlock in this process.

    That is: the installed jaxlib is in :data:`FAN_OUT_JAXLIB` (an unknown version
    counts as affected) **and** the intra-op pool has more than one thread -- the
    running pool if the backend has started (:func:`intra_op_threads`), else the size
    the environment will give it.  Starts nothing.
    """
    v = _jaxlib_version()
    if v is not None and not (FAN_OUT_JAXLIB[0] <= v < FAN_OUT_JAXLIB[1]):
        return False
    running = intra_op_threads()
    return (running if running is not None else _configured_pool_size()) > 1


def configure(threads: int = 1, *, override: bool = False, cpu_devices=None) -> RuntimeStatus:
    """Size XLA's CPU intra-op pool so that batched LAPACK calls cannot deadlock, and
    optionally give JAX one CPU device per core.

    **Call before JAX's CPU backend starts** (see the module docstring); a later
    call warns (``RuntimeWarning``) and changes nothing.  Idempotent.

    Args:
        threads: pool size.  1 (the default) is the only value that rules
            the deadlock out: a pool of ``p > 1`` threads hangs as soon as ``p``
            batched LAPACK calls run at once, and how many do depends on the
            program's graph (measured: 2 hangs, 8 passed the reproduction at 5.4x
            the run time of 1 on 2 cores).
        override: replace a ``PJRT_NPROC`` (or a CPU device count) that the
            environment or the user already set (default: keep the user's value,
            warn if ``PJRT_NPROC`` is not 1).
        cpu_devices: ``None`` (default: JAX's default, one CPU device), ``"cores"``
            (one CPU device per schedulable core: :func:`cpu_cores`) or a positive
            int; set through ``jax.config.update("jax_num_cpu_devices", n)``.  Every
            core is then used by :func:`jaxplat.runtime.batching.run_batched`, which
            shards its samples over the devices.  The client gives every device a
            pool thread, so with ``n > 1`` devices the pool has ``n`` threads: a
            ``jit(vmap(...))`` of batched LAPACK calls *outside* ``run_batched`` can
            then deadlock again (``run_batched`` itself falls back to ``lax.map``
            with batch 1 there: ``docs/batching.md``).  A device count that the
            user gave (``XLA_FLAGS`` :data:`FORCE_DEVICES_FLAG`, or
            ``jax_num_cpu_devices`` already set) is kept unless ``override``.

    Returns:
        :class:`RuntimeStatus`.

    Raises:
        XlaRuntimeError: ``threads`` is not a positive integer, or ``cpu_devices`` is
            neither ``None``, ``"cores"`` nor a positive integer.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise XlaRuntimeError(f"threads must be a positive int; got {threads!r}")
    n_dev = None if cpu_devices is None else cpu_device_count(cpu_devices)
    want = str(threads)
    running = intra_op_threads()
    if running is not None:
        import jax

        have = len(jax.devices("cpu"))  # the backend runs already: listing its devices starts nothing
        ok = running == max(threads, have) and (n_dev is None or n_dev == have)
        if not ok:
            risk = (" jit(vmap(...)) over batched LAPACK calls (solve, cholesky, eigh) can "
                    "deadlock." if running > 1 else "")
            dev = "" if n_dev is None else f" and {have} CPU device(s) (asked for {n_dev})"
            warnings.warn(
                f"jaxplat.runtime.xla.configure({threads}) called after JAX's CPU backend started "
                f"with {running} intra-op thread(s){dev}; the running backend cannot be changed.{risk} "
                f"Call configure() before the first JAX computation, or start Python with "
                f"{POOL_ENV}={threads}.", RuntimeWarning, stacklevel=2)
        return RuntimeStatus(threads, os.environ.get(POOL_ENV), running, ok, have)
    current = os.environ.get(POOL_ENV)
    effective = True
    if current is not None and current != want and not override:
        warnings.warn(
            f"{POOL_ENV}={current!r} is set in the environment; keeping it (pass override=True "
            f"to replace it). Only {POOL_ENV}=1 rules out the batched-LAPACK deadlock.",
            RuntimeWarning, stacklevel=2)
        effective = False
    else:
        os.environ[POOL_ENV] = want
    if n_dev is not None:
        import jax

        user = _forced_devices()
        if user is not None and user != n_dev and not override:
            n_dev = user  # the user's own device count (XLA_FLAGS or jax_num_cpu_devices) stays
        else:
            jax.config.update("jax_num_cpu_devices", n_dev)
    return RuntimeStatus(threads, os.environ.get(POOL_ENV), None, effective, n_dev)


def runtime_record() -> dict:
    """Devices and threads this process computes with (for a run's ``summary.json``).

    Keys: ``devices`` (every process's), ``local_devices``, ``processes``, ``platform``,
    ``cpu_cores`` (schedulable, :func:`cpu_cores`), ``xla_pool_threads``
    (:func:`intra_op_threads`), ``pjrt_nproc`` (the environment's ``PJRT_NPROC``) and
    ``openblas_threads`` (``{library: threads}`` of every loaded OpenBLAS).  Starts the
    backend if it has not started (call it after the computation).
    """
    import jax

    return dict(devices=len(jax.devices()), local_devices=len(jax.local_devices()), processes=jax.process_count(),
                platform=jax.default_backend(), cpu_cores=cpu_cores(), xla_pool_threads=intra_op_threads(),
                pjrt_nproc=os.environ.get(POOL_ENV), openblas_threads=blas_thread_counts())


def check_environment() -> None:
    """Refuse, before JAX's backend starts, an ``XLA_FLAGS`` CPU device count that XLA cannot
    use (:data:`FORCE_DEVICES_FLAG` not a positive integer: XLA fails with an internal error or
    aborts).  Starts nothing.

    Raises:
        UserError: one line naming the variable and the value.
    """
    for flag in os.environ.get("XLA_FLAGS", "").split():
        if flag.startswith(FORCE_DEVICES_FLAG + "="):
            value = flag.split("=", 1)[1]
            try:
                ok = int(value) >= 1
            except ValueError:
                ok = False
            if not ok:
                raise UserError(f"XLA_FLAGS {flag}: the CPU device count must be a positive integer")


def start_backend() -> None:
    """Start JAX's backend now, so that an environment in which it cannot start is one clear line.

    Call it where the backend may start (after :func:`configure` and, in a multi-process
    run, after :func:`jaxplat.runtime.distributed.join`).  ``JAX_PLATFORMS=cuda`` on a machine
    without a GPU fails inside JAX with a bare ``AssertionError``, an unknown platform with a
    ``RuntimeError``: both become a :class:`~jaxplat.errors.UserError` naming
    ``JAX_PLATFORMS`` (and ``XLA_FLAGS`` when set).

    Raises:
        UserError: the backend cannot start (or :func:`check_environment` refuses ``XLA_FLAGS``).
    """
    check_environment()
    import jax

    try:
        jax.devices()
    except Exception as e:  # AssertionError (a platform without devices), RuntimeError (unknown, failing)
        env = [f"{k}={os.environ[k]!r}" for k in ("JAX_PLATFORMS", "XLA_FLAGS") if os.environ.get(k)]
        why = " ".join(str(e).split()) or "no device of that platform here"
        raise UserError(f"JAX cannot start its backend{' with ' + ', '.join(env) if env else ''}: {why} "
                        "(JAX_PLATFORMS=cpu runs on the CPU)") from None
