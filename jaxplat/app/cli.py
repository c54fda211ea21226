"""The ``jaxplat`` command line.

::

    jaxplat modal  [--n-sub N] [--n-modes K] [--json] [--config FILE] [--set KEY=VALUE ...]
    jaxplat export json|opensees|apdl|statespace --out FILE [--n-sub N] [--config FILE] [--set ...]
    jaxplat plot   modes|geometry|frf --out DIR [--n-sub N] [--config FILE] [--set ...]
    jaxplat run    NAME|FILE.toml --out DIR [--set KEY=VALUE ...] [--quiet]
                   [--coordinator HOST:PORT --num-processes N --process-id I] [--local-devices K]
    jaxplat config [NAME|FILE.toml] [--set ...]      (print the resolved configuration)

Every user error (bad configuration or design: :class:`~jaxplat.errors.ConfigError`,
:class:`~jaxplat.errors.DesignError`; a file that cannot be read or written) prints
one line ``jaxplat: error: ...`` on stderr and exits with status 2.  Anything else is
an internal error: one line ``jaxplat: internal error: ...`` and status 1
(``--debug`` prints the traceback).  ``-q/--quiet`` silences progress messages,
``-v/--verbose`` enables debug logging (logger ``"jaxplat"``).  The command line runs
in float64 (``jax_enable_x64`` is switched on in :func:`main`; the library itself
never does) and ends a batched run that hangs (:func:`jaxplat.runtime.exit_on_hang`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from ..errors import ConfigError, DesignError, NonFiniteError, Terminated, UserError
from .config import (
    apply_overrides,
    design_from_config,
    get,
    load_config,
    resolved_config,
    run_metadata,
    validate_config,
)
from .rundir import RunDirectory

__all__ = ["main", "build_parser", "UserError"]

log = logging.getLogger("jaxplat")


def io_strict(obj, name):
    from ..io import strict_json

    return strict_json(obj, name=name)


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line on stderr (exit 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        sys.stderr.write(f"jaxplat: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


# --------------------------------------------------------------------------- helpers
def _one_line(e: BaseException) -> str:
    msg = str(e) or type(e).__name__
    if isinstance(e, OSError) and e.filename:
        msg = f"{e.filename}: {e.strerror or type(e).__name__}"
    return " ".join(msg.split())


def _setup_logging(args) -> None:
    level = logging.INFO
    if getattr(args, "quiet", False):
        level = logging.WARNING
    if getattr(args, "verbose", 0):
        level = logging.DEBUG
    log.setLevel(level)
    for h in list(log.handlers):
        if getattr(h, "_jaxplat_cli", False):
            log.removeHandler(h)
    h = logging.StreamHandler(sys.stderr)
    h._jaxplat_cli = True  # type: ignore[attr-defined]
    h.setFormatter(logging.Formatter("jaxplat: %(message)s"))
    log.addHandler(h)
    log.propagate = False


def _config_from_args(args) -> dict:
    """Config from ``--config`` (or the empty config), ``--n-sub`` and ``--set``."""
    cfg = load_config(args.config) if getattr(args, "config", None) else validate_config({}, "<defaults>")
    sets = list(getattr(args, "set", None) or [])
    if getattr(args, "n_sub", None) is not None:
        sets.append(f"design.n_sub={args.n_sub}")
    return apply_overrides(cfg, sets)


def _design(cfg):
    return design_from_config(cfg, "--set")


def _modes(design, n):
    from ..structure.modal import checked_modes

    return checked_modes(design, n)


def _use_agg() -> None:
    """Non-interactive matplotlib backend for the command line (the library never sets one)."""
    import matplotlib

    matplotlib.use("Agg")


def _int_arg(name: str, value, lo: int, hi: int) -> int:
    """A command-line integer within ``lo..hi`` (else a one-line ConfigError naming the option)."""
    if value is None or isinstance(value, bool) or not lo <= int(value) <= hi:
        raise ConfigError(f"{name} {value}: must be an integer in {lo}..{hi}")
    return int(value)


def _reduced_plant(design, cfg):
    from ..plant.statespace import reduced_plant

    return reduced_plant(design, n_modes=int(get(cfg, "controller.n_modes")))


def _noise_intensity(cfg, q):
    import numpy as np

    from ..plant.disturbance import white_noise_intensity

    w = float(white_noise_intensity(float(get(cfg, "disturbance.rms")), float(get(cfg, "disturbance.f_max"))))
    return w * np.eye(q)


# --------------------------------------------------------------------------- commands
def cmd_modal(args) -> int:
    import numpy as np

    from ..structure.modal import (
        PAPER_MODE_KINDS,
        PAPER_TABLE3_ANSYS,
        PAPER_TABLE3_EQUATION,
        classify_modes,
    )

    cfg = _config_from_args(args)
    design = _design(cfg)
    n = _int_arg("--n-modes", args.n_modes, 1, 6 * 25 * 64)
    m = _modes(design, n)
    f = np.asarray(m.frequencies_hz, dtype=np.float64)
    kinds = list(classify_modes(m, design))
    if args.json:
        out = {
            "n_dof": int(m.cmap.n_dof),
            "frequencies_hz": f.tolist(),
            "mode_kinds": kinds,
            "n_sub": int(design.n_sub),
            "paper_ansys_hz": list(PAPER_TABLE3_ANSYS),
            "paper_equation_hz": list(PAPER_TABLE3_EQUATION),
        }
        print(json.dumps(out))
        return 0
    print(f"Modal analysis: {m.cmap.n_dof} DOF (n_sub = {design.n_sub}); paper: Table 3")
    head = f"{'mode':>4}  {'kind':<10}  {'paper kind':<10}  {'ANSYS':>8}  {'paper eq.':>9}  {'jaxplat':>10}  {'rel. err.':>10}"
    print(head)
    print(f"{'':>4}  {'':<10}  {'':<10}  {'(Hz)':>8}  {'(Hz)':>9}  {'(Hz)':>10}  {'vs eq.':>10}")
    print("-" * len(head))
    for i in range(n):
        if i < len(PAPER_TABLE3_EQUATION):
            ans, eq, pk = PAPER_TABLE3_ANSYS[i], PAPER_TABLE3_EQUATION[i], PAPER_MODE_KINDS[i]
            err = f"{(f[i] - eq) / eq:+10.2e}"
            print(f"{i + 1:>4}  {kinds[i]:<10}  {pk:<10}  {ans:>8.2f}  {eq:>9.2f}  {f[i]:>10.4f}  {err}")
        else:
            print(f"{i + 1:>4}  {kinds[i]:<10}  {'':<10}  {'':>8}  {'':>9}  {f[i]:>10.4f}  {'':>10}")
    return 0


def cmd_export(args) -> int:
    from .. import io

    cfg = _config_from_args(args)
    design = _design(cfg)
    out = Path(args.out)
    fmt = args.format
    if fmt == "json":
        path = io.export_json(design, out, n_modes=args.n_modes)
    elif fmt == "opensees":
        path = io.export_opensees(design, out, n_modes=args.n_modes)
    elif fmt == "apdl":
        path = io.export_apdl(design, out, n_modes=args.n_modes, element=args.element)
    elif fmt == "statespace":
        res = _reduced_plant(design, cfg)
        q = int(res.plant.E.shape[1])
        path = io.save_statespace(out, res.plant, noise_psd=_noise_intensity(cfg, q), omega=res.omega, zeta=res.zeta)
    else:  # pragma: no cover - argparse restricts choices
        raise UserError(f"unknown export format {fmt!r}")
    log.info("wrote %s", path)
    return 0


def cmd_plot(args) -> int:
    import numpy as np

    from .. import plot

    _use_agg()
    cfg = _config_from_args(args)
    design = _design(cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dpi = _int_arg("--dpi", args.dpi, 10, 1200) if args.dpi is not None else int(get(cfg, "output.dpi"))
    written = []
    if args.what in ("geometry", "modes"):
        written.append(plot.save(plot.plot_geometry(design), out / "geometry.png", dpi))
    if args.what == "modes":
        written.append(plot.save(plot.plot_modes(design, n=args.n_modes), out / "modes.png", dpi))
    if args.what == "frf":
        from ..control.response import frf

        plant = _reduced_plant(design, cfg).plant
        f_max = float(get(cfg, "disturbance.f_max"))
        freqs = np.geomspace(max(1.0, f_max / 1000.0), f_max, 1500)
        h = np.asarray(frf(plant, freqs, inputs="w"))
        fig = plot.plot_frf(freqs, h, labels=[f"sensor {i + 1}" for i in range(h.shape[1])],
                            input_labels=["w_x", "w_y", "w_z"][: h.shape[2]] if h.shape[2] <= 3 else None,
                            title="Open-loop disturbance-to-sensor FRF", ylabel="|H| (dB re 1 V/N)")
        written.append(plot.save(fig, out / "frf.png", dpi))
    for p in written:
        log.info("wrote %s", p)
    return 0


def cmd_config(args) -> int:
    cfg = load_config(args.experiment) if args.experiment else validate_config({}, "<defaults>")
    cfg = apply_overrides(cfg, args.set or [])
    if args.schema:
        from .config import kind_of, schema_table

        print(schema_table(kind_of(cfg) if args.experiment else None))
        return 0
    print(json.dumps(resolved_config(cfg), indent=1))
    return 0


def _write_json(path: Path, obj) -> None:
    from ..io import write_text

    write_text(path, json.dumps(obj, indent=1, default=str) + "\n")


def cmd_run(args) -> int:
    from .studies import runner as study_runner

    group, given = _join_processes(args)  # before loading the configuration: validating it starts JAX
    cfg = load_config(args.experiment)
    overrides = list(args.set or [])
    if getattr(args, "samples", None) is not None:
        overrides.append(f"montecarlo.samples={args.samples}")
    if getattr(args, "from_run", None) is not None:  # a JSON string is a TOML basic string
        overrides.append("montecarlo.from_run=" + json.dumps(str(args.from_run)))
    cfg = apply_overrides(cfg, overrides)
    kind = get(cfg, "experiment.kind")
    if given and kind != "montecarlo":
        raise ConfigError(f"{', '.join(given)}: only for montecarlo experiments (this one is {kind!r})")
    runner = study_runner(kind)
    if group is not None and group.process_id != 0:
        return _run_as_helper(runner, cfg, args, group)
    _use_agg()
    resolved = resolved_config(cfg)
    rd = RunDirectory(args.out, overwrite=bool(getattr(args, "overwrite", False)))
    out = rd.stage
    rd.write_json("config.json", resolved)
    meta = run_metadata()
    run = {
        "experiment": {"kind": kind, "name": get(resolved, "experiment.name"), "source": str(args.experiment),
                       "overrides": overrides},
        "seeds": {"experiment": get(resolved, "experiment.seed"), "disturbance": get(resolved, "disturbance.seed")},
        "status": "running",
        "output": str(Path(args.out)),
        **meta,
    }
    if group is not None:
        import jax

        run["processes"] = dict(count=group.num_processes, devices=len(jax.devices()), coordinator=group.coordinator)
    rd.write_json("run.json", run)
    log.info("running %s experiment %r -> %s", kind, run["experiment"]["name"], args.out)
    t0 = time.perf_counter()
    status, result = "failed", None
    try:
        result = runner(resolved, out, quiet=bool(args.quiet))
        status = "ok"
    except (KeyboardInterrupt, Terminated) as e:
        status = "interrupted"
        run["reason"] = "SIGTERM" if isinstance(e, Terminated) else "SIGINT (Ctrl-C)"
        raise
    except BaseException as e:
        run["reason"] = f"{type(e).__name__}: {_one_line(e)}"
        raise
    finally:
        run["status"] = status
        run["wall_time_s"] = round(time.perf_counter() - t0, 3)
        run["finished"] = run_metadata()["timestamp"]
        run["files"] = sorted(p.name for p in out.iterdir() if p.name != "run.json") + ["run.json"]
        if status == "ok" and isinstance(result, dict):
            try:
                run["result"] = json.loads(json.dumps(io_strict(result, name="result")))
            except (TypeError, ValueError):
                pass
        rd.write_json("run.json", run)
        where = rd.commit(status)
        if status != "ok":
            log.info("run %s; its run.json is in %s", status, where)
    log.info("done in %.1f s", run["wall_time_s"])
    return 0


_PROCESS_OPTIONS = ("coordinator", "num_processes", "process_id", "local_devices")


def _join_processes(args):
    """Join a multi-process run (``--coordinator``, ...) before any JAX computation.

    Returns ``(group, given)``: the :class:`~jaxplat.runtime.distributed.ProcessGroup` (or None)
    and the process options given.
    """
    from ..runtime import distributed

    opts = {k: getattr(args, k, None) for k in _PROCESS_OPTIONS}
    group = distributed.process_group(**opts, prefix="--")
    given = [f"--{k.replace('_', '-')}" for k, v in opts.items() if v is not None]
    if not given:
        return None, given
    try:
        distributed.join(group, local_devices=None if opts["local_devices"] is None else int(opts["local_devices"]))
    except Exception as e:  # coordinator unreachable, partners missing past the timeout, JAX already started
        where = f"--coordinator {group.coordinator}: " if group is not None else "--local-devices: "
        raise UserError(f"{where}could not join the run: {type(e).__name__}: {_one_line(e)}") from e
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


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from importlib import metadata

    try:
        __version__ = metadata.version("jaxplat")
    except metadata.PackageNotFoundError:  # pragma: no cover - source tree without install
        __version__ = "unknown"

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    common.add_argument("-v", "--verbose", action="count", default=0, help="debug logging")
    common.add_argument("--debug", action="store_true", help="print the traceback of an internal error")
    cfgopts = argparse.ArgumentParser(add_help=False)
    cfgopts.add_argument("--config", metavar="FILE", help="experiment TOML file or built-in name (design, ...)")
    cfgopts.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                         help="override a configuration key (TOML value), e.g. design.piezo.thickness=0.0012")
    cfgopts.add_argument("--n-sub", type=int, metavar="N", help="finite elements per beam (design.n_sub)")

    p = _Parser(prog="jaxplat", description="Piezoelectric micro-vibration platform: FE model, "
                                            "periodic output feedback control, experiments.")
    p.add_argument("--version", action="version", version=f"jaxplat {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    m = sub.add_parser("modal", parents=[common, cfgopts], help="natural frequencies vs the paper's Table 3")
    m.add_argument("--n-modes", type=int, default=6, metavar="K", help="number of modes (default 6)")
    m.add_argument("--json", action="store_true", help="print JSON instead of a table")
    m.set_defaults(func=cmd_modal)

    e = sub.add_parser("export", parents=[common, cfgopts], help="write the model for other tools")
    e.add_argument("format", choices=["json", "opensees", "apdl", "statespace"])
    e.add_argument("--out", required=True, metavar="FILE", help="output file")
    e.add_argument("--n-modes", type=int, default=6, metavar="K", help="reference modes (default 6)")
    e.add_argument("--element", choices=["BEAM188", "BEAM4"], default="BEAM188", help="APDL beam element")
    e.set_defaults(func=cmd_export)

    pl = sub.add_parser("plot", parents=[common, cfgopts], help="figures of the model")
    pl.add_argument("what", choices=["modes", "geometry", "frf"])
    pl.add_argument("--out", required=True, metavar="DIR", help="output directory")
    pl.add_argument("--n-modes", type=int, default=6, metavar="K", help="modes to plot (default 6)")
    pl.add_argument("--dpi", type=int, default=None, help="resolution (default: output.dpi)")
    pl.set_defaults(func=cmd_plot)

    from .schema import KINDS

    r = sub.add_parser("run", parents=[common], help="run an experiment (built-in name or TOML file)",
                       description="Run an experiment. Built-in experiments: " + ", ".join(KINDS) + ".")
    r.add_argument("experiment", metavar="NAME|FILE.toml")
    r.add_argument("--out", required=True, metavar="DIR", help="output directory")
    r.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], help="override a key")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the previous run in a non-empty --out directory (other files are kept)")
    r.add_argument("--samples", type=int, metavar="N", default=None,
                   help="Monte Carlo samples (shorthand for --set montecarlo.samples=N)")
    r.add_argument("--from", dest="from_run", metavar="RUN", default=None,
                   help="montecarlo: check a finished run's design and controller.npz over scatter "
                        "(shorthand for --set montecarlo.from_run=RUN)")
    dist = r.add_argument_group("multi-process run (montecarlo; docs/montecarlo.md)")
    dist.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                      help="join a jax.distributed run whose process 0 listens on HOST:PORT")
    dist.add_argument("--num-processes", metavar="N", default=None, help="processes in the run")
    dist.add_argument("--process-id", metavar="I", default=None,
                      help="this process, 0..N-1; process 0 writes --out, the others write nothing")
    dist.add_argument("--local-devices", metavar="K", default=None,
                      help="CPU devices of this process (jax_num_cpu_devices; also without --coordinator)")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("config", parents=[common], help="print the resolved configuration (or the schema)")
    c.add_argument("experiment", nargs="?", metavar="NAME|FILE.toml")
    c.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], help="override a key")
    c.add_argument("--schema", action="store_true", help="list every valid key instead")
    c.set_defaults(func=cmd_config)
    return p


def _install_sigterm() -> None:
    """SIGTERM raises :class:`Terminated` in the main thread, so ``run.json`` records it."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # pragma: no cover - not the main interpreter
        return None


def main(argv=None) -> int:
    """Entry point of the ``jaxplat`` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors: answered without importing JAX
        return int(e.code) if isinstance(e.code, int) else (0 if e.code is None else 2)
    import jax

    from ..runtime import xla as xla_runtime

    jax.config.update("jax_enable_x64", True)
    if xla_runtime.intra_op_threads() is None:  # before JAX's CPU backend starts (docs/batching.md)
        xla_runtime.configure()
    _setup_logging(args)
    from ..runtime.process import exit_on_hang

    previous = _install_sigterm()
    try:
        with exit_on_hang():
            return int(args.func(args) or 0)
    except (ConfigError, DesignError, NonFiniteError, UserError, OSError) as e:
        if getattr(args, "verbose", 0) or getattr(args, "debug", False):
            log.debug("traceback", exc_info=True)
        sys.stderr.write(f"jaxplat: error: {_one_line(e)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("jaxplat: interrupted\n")
        return 130
    except Terminated:
        sys.stderr.write("jaxplat: terminated (SIGTERM)\n")
        return 143
    except Exception as e:  # an internal error: one line, status 1 (traceback with --debug)
        if getattr(args, "debug", False):
            import traceback

            traceback.print_exc()
        sys.stderr.write(f"jaxplat: internal error: {type(e).__name__}: {_one_line(e)} "
                         "(please report it; --debug shows the traceback)\n")
        return 1
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
