"""Evaluate a per-sample function over many samples, in chunks, sharded over devices.

:func:`run_batched` is the one batching mechanism of the package (Monte Carlo,
Pareto fronts, benchmarks).  Each chunk is a 1-D array of sample indices sharded over
all devices with a 1-D :class:`jax.sharding.Mesh` (axis ``"samples"``) and
:class:`~jax.sharding.NamedSharding`; :func:`jax.shard_map` runs the per-device part:
``vmap`` (the default of the studies), ``lax.map(..., batch_size=b)``, or
(``strategy="loop"``) a Python loop of jitted calls on one device.  See
docs/batching.md for the jaxlib 0.10 CPU LAPACK deadlock that batched LAPACK calls hit
on a multi-thread XLA pool, and :func:`jaxplat.runtime.xla.configure`, which rules it
out (the CLI calls it before JAX starts).

Pure: it never ends the process.  A :class:`jaxplat.runtime.process.Watchdog` passed in by an
entry point reports (and, if that entry point asked for it, ends) a hung chunk.
"""

from __future__ import annotations

import logging
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ..errors import ConfigError
from .process import Progress, Watchdog
from .xla import deadlock_possible, intra_op_threads

__all__ = ["run_batched", "fallback_record", "measure_strategies", "STRATEGIES"]

log = logging.getLogger("jaxplat")

STRATEGIES = ("map", "vmap", "loop")


def _to_host(tree):
    if jax.process_count() > 1:  # jax.distributed: tests/test_distributed.py runs 2 processes
        from jax.experimental import multihost_utils

        return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


#: Compiled programs of run_batched(..., args=...) (a small FIFO memo; see its docstring).
_COMPILED: dict = {}
_COMPILED_MAX = 16


def _cache_key(fn, strategy, chunk, bs, devices, args):
    leaves, treedef = jax.tree_util.tree_flatten(args)
    return (fn, strategy, int(chunk), int(bs), tuple(d.id for d in devices), treedef,
            tuple((tuple(np.shape(x)), str(jnp.result_type(x))) for x in leaves))


def _remember(key, compiled):
    if key is None:
        return
    if len(_COMPILED) >= _COMPILED_MAX:
        _COMPILED.pop(next(iter(_COMPILED)))
    _COMPILED[key] = compiled


def fallback_record(timing: dict) -> dict:
    """The fallback entries of a :func:`run_batched` timing (empty when the requested strategy ran).

    For the ``batching`` records of the studies: ``requested_strategy``,
    ``requested_batch_size`` and ``fallback`` (the reason).
    """
    return {k: timing[k] for k in ("requested_strategy", "requested_batch_size", "fallback") if k in timing}


def run_batched(fn, n: int, *, chunk: int = 64, strategy: str = "map", batch_size: int = 1,
                devices=None, progress: bool = True, label: str = "montecarlo",
                watchdog_s: float | None = 120.0, timeout_s: float | None = None,
                watchdog: Watchdog | None = None, args: tuple | None = None):
    """Evaluate ``fn(i)`` for ``i = 0 .. n-1`` in chunks sharded over devices.

    Args:
        fn: ``fn(i) -> PyTree of arrays`` for an int32 scalar ``i`` (pure JAX).
        n: number of samples.
        chunk: samples per device per chunk (a chunk holds ``chunk * n_devices`` samples;
            fewer, ``ceil(n / n_devices)`` per device, when ``n`` is smaller: the padding of
            the last chunk is computed and dropped).
            Memory per device is bounded by one chunk whatever the device count.  Sample
            ``i`` is the same on any number of devices; its results agree to round-off
            (~1e-12 relative: XLA compiles the partitioned and the 1-device programs with
            different fusion orders), tested on 1 vs 4 devices.
        strategy: ``"map"`` (``lax.map(fn, idx, batch_size=batch_size)`` on each device's
            shard), ``"vmap"`` (``vmap(fn)`` on each shard) or ``"loop"`` (Python loop of a
            jitted ``fn``, first device only).
        batch_size: inner vectorisation width of ``"map"``.

            Where batched LAPACK calls could deadlock (:func:`jaxplat.runtime.xla.
            deadlock_possible`: an affected jaxlib and an XLA CPU pool of more than one
            thread, i.e. ``configure()`` not called, or several CPU devices in the
            process, which get at least one pool thread each), ``"vmap"`` and ``"map"``
            with ``batch_size > 1`` run as ``"map"`` with ``batch_size = 1`` instead: the
            same samples, equal to round-off, recorded in ``timing["fallback"]``.
        devices: devices to use (default ``jax.devices()``: all of them, every process;
            with several processes every process gets all ``n`` results, in sample
            order: :mod:`jaxplat.runtime.distributed`).
        progress: progress bar on stderr.
        watchdog_s: warn when the compilation or a chunk runs longer (None: off).
        timeout_s: log an error when a chunk runs longer than this (None: off).  The
            library never ends the process; an entry point that wants a hung run ended
            passes its own ``watchdog`` (:class:`jaxplat.runtime.process.Watchdog` with
            ``exit_on_timeout=True``), which then replaces ``watchdog_s``/``timeout_s``.
        watchdog: an existing watchdog to report phases to (not closed here).
        args: optional tuple of PyTrees passed as ``fn(i, *args)`` (replicated on every
            device).  With ``args`` the compiled program is kept (a small in-process
            cache keyed by ``fn``, the strategy, the chunk, the devices and the
            structure, shapes and dtypes of ``args``), so a module-level ``fn`` called
            again with new values of the same shapes (another design, another
            controller) is not compiled again; ``timing["compile_s"]`` is then 0.

    Returns:
        ``(out, timing)``: ``out`` the PyTree of NumPy arrays with leading axis n (sample
        order), ``timing`` a dict with ``compile_s``, ``run_s`` (after compilation),
        ``chunk_s`` (list), ``devices``, ``chunk``, ``strategy``, ``batch_size`` (what
        ran); after a fallback also ``requested_strategy``, ``requested_batch_size`` and
        ``fallback`` (why).
    """
    n = int(n)
    if n < 1:
        raise ConfigError(f"n must be >= 1, got {n}")
    # the devices first: listing them starts the CPU backend, whose pool size the check reads
    devices = list(jax.devices() if devices is None else devices)
    nd = len(devices)
    requested = (strategy, int(batch_size))
    fallback = None
    if (strategy == "vmap" or (strategy == "map" and int(batch_size) > 1)) and deadlock_possible():
        # A multi-thread XLA pool (configure() not called, or several CPU devices in the
        # process: the pool has at least one thread per device) and a jaxlib whose batched
        # LAPACK kernels fan out and block: vmap could hang (docs/batching.md).  lax.map
        # with batch 1 calls every LAPACK kernel unbatched, which runs inline: same
        # samples, results equal to round-off.
        fallback = (f"strategy={strategy}{f' batch_size={batch_size}' if strategy == 'map' else ''} -> map "
                    "batch_size=1: the XLA CPU pool has more than one thread "
                    f"({intra_op_threads() or 'not started'}; several CPU devices, or xla_runtime.configure() "
                    "not called) and this jaxlib's batched LAPACK calls can deadlock on it")
        log.info("%s: %s", label, fallback)
        strategy, batch_size = "map", 1
    own_wd = watchdog is None
    wd = Watchdog(watchdog_s, timeout_s, label) if own_wd else watchdog
    bar = Progress(n, label, progress)
    outs = []
    chunk_s = []
    try:
        a = () if args is None else tuple(args)
        if strategy == "loop":
            f = jax.jit(fn)
            wd.phase("compile")
            t0 = time.perf_counter()
            key = _cache_key(fn, strategy, 1, 1, devices[:1], a) if args is not None else None
            compiled = _COMPILED.get(key) if key is not None else None
            if compiled is None:
                compiled = f.lower(jnp.int32(0), *a).compile()
                _remember(key, compiled)
            compile_s = time.perf_counter() - t0
            t1 = time.perf_counter()
            done = 0
            while done < n:
                m = min(chunk, n - done)
                wd.phase(f"samples {done}-{done + m - 1}")
                tc = time.perf_counter()
                part = [compiled(jnp.int32(i), *a) for i in range(done, done + m)]
                part = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *part)
                chunk_s.append(time.perf_counter() - tc)
                outs.append(part)
                done += m
                bar.update(done, force=True)
            run_s = time.perf_counter() - t1
            nd_used = 1
            chunk_used = int(chunk)
        elif strategy in ("map", "vmap"):
            # the per-device program is the same for any nd; no larger than the samples need
            # (a chunk is padded with copies of the last sample, computed and dropped)
            chunk_used = max(1, min(int(chunk), math.ceil(n / nd))) * nd
            mesh = Mesh(np.asarray(devices), ("samples",))
            sh = NamedSharding(mesh, P("samples"))
            bs = int(batch_size)

            def local(idx, aa):
                def f1(i):
                    return fn(i, *aa)

                if strategy == "vmap":
                    return jax.vmap(f1)(idx)
                if bs <= 1:  # a plain scan: no vmap of the LAPACK calls at all
                    return jax.lax.map(f1, idx)
                return jax.lax.map(f1, idx, batch_size=min(bs, idx.shape[0]))

            prog = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P("samples"), P()), out_specs=P("samples"),
                                         check_vma=False))
            a = jax.device_put(a, NamedSharding(mesh, P()))
            wd.phase("compile")
            t0 = time.perf_counter()
            key = _cache_key(fn, strategy, chunk_used, bs, devices, a) if args is not None else None
            compiled = _COMPILED.get(key) if key is not None else None
            if compiled is None:
                compiled = prog.lower(jax.ShapeDtypeStruct((chunk_used,), jnp.int32, sharding=sh), a).compile()
                _remember(key, compiled)
            compile_s = time.perf_counter() - t0
            t1 = time.perf_counter()
            done = 0
            k = 0
            while done < n:
                m = min(chunk_used, n - done)
                idx = np.minimum(np.arange(done, done + chunk_used), n - 1).astype(np.int32)
                arr = jax.make_array_from_callback((chunk_used,), sh, lambda ix, idx=idx: idx[ix])
                wd.phase(f"chunk {k + 1}/{int(math.ceil(n / chunk_used))}")
                tc = time.perf_counter()
                res = _to_host(compiled(arr, a))
                chunk_s.append(time.perf_counter() - tc)
                outs.append(jax.tree_util.tree_map(lambda x, m=m: x[:m], res))
                done += m
                k += 1
                bar.update(done, force=True)
            run_s = time.perf_counter() - t1
            nd_used = nd
        else:
            raise ConfigError(f"strategy must be 'map', 'vmap' or 'loop', got {strategy!r}")
    finally:
        wd.phase(None)
        if own_wd:
            wd.close()
        bar.close()
    out = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)
    timing = dict(compile_s=compile_s, run_s=run_s, chunk_s=chunk_s, devices=nd_used, chunk=chunk_used,
                  strategy=strategy, batch_size=int(batch_size) if strategy == "map" else None)
    if fallback is not None:
        timing.update(requested_strategy=requested[0], requested_batch_size=requested[1], fallback=fallback)
    return out, timing


def measure_strategies(fn, n: int = 32, batch_sizes=(1, 4, 8), repeats: int = 2, devices=None,
                       include_vmap: bool = True, timeout_s: float | None = None) -> dict:
    """Per-sample time of vmap, lax.map(batch_size=b) and a loop of jitted calls.

    Each strategy is compiled once (``compile_s``) and then run ``repeats`` times over
    ``n`` samples in one chunk; ``per_sample_s`` is the median run time / n.
    """
    res = {}
    cases = [("loop", 1)] + [("map", b) for b in batch_sizes] + ([("vmap", None)] if include_vmap else [])
    for strat, b in cases:
        name = strat if b is None or strat == "loop" else f"map(batch_size={b})"
        times = []
        comp = None
        for _ in range(repeats):
            _, tm = run_batched(fn, n, chunk=n, strategy=strat, batch_size=b or 1, devices=devices,
                                progress=False, watchdog_s=None, timeout_s=timeout_s)
            times.append(tm["run_s"])
            comp = tm["compile_s"] if comp is None else comp
        res[name] = dict(per_sample_s=float(np.median(times)) / n, compile_s=float(comp))
    return res

