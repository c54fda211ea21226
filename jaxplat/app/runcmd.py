"""``jaxplat run``: the run directory, the processes of a multi-process run, the final ``run.json``.

Split from :mod:`jaxplat.app.cli` (which parses the command line and reports errors): a
run is joined (``--coordinator``, :func:`jaxplat.runtime.distributed.agree`), its
configuration resolved, its ``--out`` checked apart from ``--from``, its study run into
the staging directory of a :class:`~jaxplat.app.rundir.RunDirectory` and committed with
a final ``run.json`` (:func:`cmd_run`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import time
from pathlib import Path

from ..errors import ConfigError, Interrupted, ProcessLost, UserError
from . import interrupts
from .config import apply_overrides, get, load_config, resolved_config, run_metadata
from .rundir import RunDirectory

__all__ = ["cmd_run", "one_line", "use_agg", "io_strict", "PROCESS_OPTIONS"]

log = logging.getLogger("jaxplat")


def io_strict(obj, name):
    from ..io import strict_json

    return strict_json(obj, name=name)


def one_line(e: BaseException) -> str:
    msg = str(e) or type(e).__name__
    if isinstance(e, OSError) and e.filename:
        msg = f"{e.filename}: {e.strerror or type(e).__name__}"
    return " ".join(msg.split())


def use_agg() -> None:
    """Non-interactive matplotlib backend for the command line (the library never sets one)."""
    import matplotlib

    matplotlib.use("Agg")


def cmd_run(args) -> int:
    from ..runtime import distributed
    from .studies import runner as study_runner

    group, given = _join_processes(args)  # before loading the configuration: validating it starts JAX
    try:
        cfg = load_config(args.experiment)
        overrides = list(args.set or [])
        if getattr(args, "samples", None) is not None:
            overrides.append(f"montecarlo.samples={args.samples}")
        if getattr(args, "from_run", None) is not None:  # a JSON string is a TOML basic string
            if not str(args.from_run).strip():
                raise ConfigError("--from '': empty run directory name (leave --from out for the paper's POF)")
            from_kind = get(cfg, "experiment.kind")
            if from_kind not in FROM_KINDS:
                raise ConfigError(f"--from: only for {' and '.join(FROM_KINDS)} experiments (this one is {from_kind!r})")
            overrides.append(f"{from_kind}.from_run=" + json.dumps(str(args.from_run)))
        cfg = apply_overrides(cfg, overrides)
        kind = get(cfg, "experiment.kind")
        if given and kind != "montecarlo":
            raise ConfigError(f"{', '.join(given)}: only for montecarlo experiments (this one is {kind!r})")
        if kind in FROM_KINDS and get(cfg, f"{kind}.from_run"):
            _check_out_apart(args.out, str(get(cfg, f"{kind}.from_run")))
        runner = study_runner(kind)
        record = {"command": f"jaxplat run {kind}", **resolved_config(cfg)} if group is not None else None
    except Exception as e:
        if group is not None:  # the other processes are told, and end with one line naming this error
            with contextlib.suppress(ProcessLost):  # (they are gone already: this process's own error stays)
                distributed.agree({}, failed=one_line(e))
        raise
    if group is not None:  # every process runs the same (process 0 alone writes [output] and simulates)
        distributed.agree(record, ignore=("output.", "montecarlo.sim_samples"))
    if group is not None and group.process_id != 0:
        return _run_as_helper(runner, cfg, args, group)
    use_agg()
    resolved = resolved_config(cfg)
    run = {
        "experiment": {"kind": kind, "name": get(resolved, "experiment.name"), "source": str(args.experiment),
                       "overrides": overrides},
        "seeds": {"experiment": get(resolved, "experiment.seed"), "disturbance": get(resolved, "disturbance.seed")},
        "status": "running",
        "output": str(Path(args.out)),
        **run_metadata(),
    }
    if group is not None:
        import jax

        run["processes"] = dict(count=group.num_processes, devices=len(jax.devices()), coordinator=group.coordinator)
    rd = None
    status, result = "failed", None
    t0 = time.perf_counter()
    try:
        with interrupts.deferred():  # a signal waits until run.json exists, then ends the run
            rd = RunDirectory(args.out, overwrite=bool(getattr(args, "overwrite", False)))
            rd.write_json("config.json", resolved)
            rd.write_json("run.json", run)
        log.info("running %s experiment %r -> %s", kind, run["experiment"]["name"], args.out)
        result = runner(resolved, rd.stage, quiet=bool(args.quiet))
        status = "ok"
    except (Interrupted, KeyboardInterrupt) as e:
        interrupts.acknowledge()
        status = "interrupted"
        run["reason"] = e.reason if isinstance(e, Interrupted) else interrupts.reason(signal.SIGINT)
        raise
    except BaseException as e:
        sig = interrupts.unacknowledged()
        if sig is not None:  # the signal's exception was turned into this one (raised inside a callback)
            interrupts.acknowledge()
            status = "interrupted"
            run["reason"] = interrupts.reason(sig)
            raise Interrupted(sig) from e
        if rd is not None and isinstance(e, OSError):  # name the file as the user will find it
            e.filename = rd.where(e.filename) if e.filename else e.filename
            e.filename2 = rd.where(e.filename2) if e.filename2 else e.filename2
        run["reason"] = f"{type(e).__name__}: {one_line(e)}"
        raise
    finally:
        if rd is not None:
            with interrupts.deferred(raise_after=False):  # nothing interrupts the writing of run.json
                _finish_run(rd, run, status, result, t0)
    log.info("done in %.1f s", run["wall_time_s"])
    v = result.get("verdict") if isinstance(result, dict) else None
    if isinstance(v, dict) and v.get("line"):  # the last line: what the run says, in one sentence
        (log.info if v.get("ok") else log.warning)("verdict: %s", v["line"])
    return 0


#: The experiments that read a finished run (``--from RUN``, the key ``<kind>.from_run``).
FROM_KINDS = ("montecarlo", "rwa")


def _check_out_apart(out, source) -> None:
    """Refuse an ``--out`` equal to, inside or containing the run ``--from`` reads (its files
    would be replaced or removed by the run that reads them)."""
    o, f = Path(os.path.realpath(out)), Path(os.path.realpath(source))
    if o == f or f in o.parents or o in f.parents:
        how = "is" if o == f else ("is inside" if f in o.parents else "contains")
        raise ConfigError(f"--out {out}: {how} the run that --from {source} reads; choose another --out")


def _finish_run(rd: RunDirectory, run: dict, status: str, result, t0: float) -> None:
    """Write the final ``run.json`` and move the run into ``--out`` (:meth:`RunDirectory.commit`).

    A commit that cannot be done after a failed or interrupted run is logged (the
    run's own error is what the user sees); after a successful one it is the error.
    """
    run["status"] = status
    run["wall_time_s"] = round(time.perf_counter() - t0, 3)
    run["finished"] = run_metadata()["timestamp"]
    try:
        names, sums = rd.manifest()
    except OSError:
        names, sums = sorted(p.name for p in rd.stage.iterdir()), {}
    run["files"] = [n for n in names if n != "run.json"] + ["run.json"]
    run["checksums"] = sums
    if status == "ok" and isinstance(result, dict):
        try:
            run["result"] = json.loads(json.dumps(io_strict(result, name="result"), allow_nan=False))
        except (TypeError, ValueError):  # undefined entries: the summary as written (nulls and reasons)
            try:
                run["result"] = json.loads((rd.stage / "summary.json").read_text(encoding="utf-8"))
            except (OSError, ValueError):
                pass
    stray = rd.unowned(run["experiment"]["kind"])
    if stray:  # a study writing a name outside its manifest (tests check none does): --overwrite keeps it
        log.debug("%s: not in the %s study's output manifest (jaxplat.app.studies.outputs): %s",
                    rd.target, run["experiment"]["kind"], ", ".join(stray[:5]))
    staged = os.path.join(str(rd.target), rd.stage.name)
    try:
        rd.write_json("run.json", run)
    except ConfigError as e:  # e.g. a full disk: the final status in place of the staged record
        _final_status_in_place(rd, run, staged)
        msg = f"{one_line(e)}; the {status} run was not moved into --out: it is in {staged}"
        if status == "ok":
            raise ConfigError(msg) from None
        log.error("%s", msg)
        return
    try:
        where = rd.commit(status)
    except (OSError, ConfigError) as e:
        if status == "ok":
            if isinstance(e, OSError):
                raise ConfigError(f"--out {rd.target}: cannot move the finished run into place: "
                                  f"{one_line(e)}; it is in {staged}") from None
            raise
        log.error("%s", one_line(e))
        return
    if status != "ok":
        log.info("run %s; its run.json is in %s", status, where)


def _final_status_in_place(rd: RunDirectory, run: dict, staged: str) -> None:
    """Make the staged ``run.json`` final when a new one cannot be written (a full disk).

    The compact record (status, reason, where the run lies) is written over the staged
    ``run.json`` in place: it is shorter than the record written at the start, so it needs
    no new block of the file system.
    """
    rec = {"status": run["status"], "reason": run.get("reason", "the final run.json could not be written"),
           "experiment": run["experiment"], "finished": run.get("finished"), "moved_into_out": False,
           "lies_in": staged}
    data = json.dumps(rec, separators=(",", ":"), default=str).encode("utf-8")
    try:
        fd = os.open(rd.stage / "run.json", os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0))
        try:
            if os.fstat(fd).st_size >= len(data):
                os.write(fd, data)
                os.ftruncate(fd, len(data))
        finally:
            os.close(fd)
    except OSError:
        pass


PROCESS_OPTIONS = ("coordinator", "num_processes", "process_id", "local_devices")


def _join_processes(args):
    """Join a multi-process run (``--coordinator``, ...) before any JAX computation.

    The options are checked first (the coordinator's address, that it resolves, that
    process 0 can listen on its port); the join then waits at most ``--join-timeout``
    seconds (a watcher thread ends the process with one line and status 2 past that,
    or at once on a signal: XLA's own timeout aborts the process with a C++ stack).

    Returns ``(group, given)``: the :class:`~jaxplat.runtime.distributed.ProcessGroup` (or None)
    and the process options given.
    """
    from ..runtime import distributed, xla  # xla: XLA_FLAGS before the join, the backend after

    opts = {k: getattr(args, k, None) for k in PROCESS_OPTIONS}
    timeout = getattr(args, "join_timeout", None)
    group = distributed.process_group(**opts, prefix="--", **({} if timeout is None else {"timeout_s": timeout}))
    given = [f"--{k.replace('_', '-')}" for k, v in opts.items() if v is not None]
    if timeout is not None and group is None:
        raise ConfigError("--join-timeout: only with --coordinator, --num-processes and --process-id")
    if not given:
        return None, given
    if group is not None:
        distributed.check_coordinator(group)
    where = f"--coordinator {group.coordinator}: " if group is not None else "--local-devices: "
    local = None if opts["local_devices"] is None else int(opts["local_devices"])
    timeout_s = None if group is None else group.timeout_s
    try:
        interrupts.bounded_call(lambda: (xla.check_environment(), distributed.join(group, local_devices=local),
                                         xla.start_backend()), timeout_s,
                                f"{where}could not join the run: not every process joined within --join-timeout "
                                f"{timeout_s} s")
    except UserError:
        raise
    except Exception as e:  # coordinator unreachable, JAX already started
        raise UserError(f"{where}could not join the run: {type(e).__name__}: {one_line(e)}") from e
    return group, given


def _run_as_helper(runner, cfg, args, group) -> int:
    """Process ``I > 0`` of a multi-process run: compute its share of the samples, write nothing.

    Process 0 writes ``--out``; this one runs the same study (the collectives need every
    process) into a temporary directory that is then deleted, without plots or the time
    simulation check (process 0's summary has them).
    """
    import tempfile

    cfg = apply_overrides(cfg, ["output.plots=false", "montecarlo.sim_samples=0"])
    with tempfile.TemporaryDirectory(prefix="jaxplat-helper-") as tmp:
        runner(resolved_config(cfg), Path(tmp), quiet=True)
    log.info("process %d of %d done; process 0 writes %s", group.process_id, group.num_processes, args.out)
    return 0


