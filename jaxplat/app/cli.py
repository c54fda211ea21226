"""The ``jaxplat`` command line.

::

    jaxplat modal  [--n-sub N] [--n-modes K] [--json] [--config FILE] [--set KEY=VALUE ...]
    jaxplat export json|opensees|apdl|statespace --out FILE [--n-sub N] [--config FILE] [--set ...]
    jaxplat plot   modes|geometry|frf --out DIR [--overwrite] [--n-sub N] [--config FILE] [--set ...]
    jaxplat run    NAME|FILE.toml --out DIR [--overwrite] [--set KEY=VALUE ...] [--quiet]
                   [--coordinator HOST:PORT --num-processes N --process-id I [--join-timeout S]]
                   [--local-devices K]
    jaxplat config [NAME|FILE.toml] [--set ...]      (print the resolved configuration)

Every user error (bad configuration or design: :class:`~jaxplat.errors.ConfigError`,
:class:`~jaxplat.errors.DesignError`; a file that cannot be read or written) prints
one line ``jaxplat: error: ...`` on stderr and exits with status 2.  Anything else is
an internal error: one line ``jaxplat: internal error: ...`` and status 1
(``--debug`` prints the traceback).  SIGINT, SIGTERM, SIGHUP and SIGQUIT end a command
with status 130, 143, 129 and 131; ``jaxplat run`` first records the run as ``interrupted``
in ``run.json`` (:mod:`jaxplat.app.interrupts`, :mod:`jaxplat.app.rundir`), from the
console script's first instruction (:mod:`jaxplat.__main__`).  ``-q/--quiet``
silences progress messages, ``-v/--verbose`` enables debug logging (logger ``"jaxplat"``).  The command line runs
in float64 (``jax_enable_x64`` is switched on in :func:`main`; the library itself
never does) and ends a batched run that hangs (:func:`jaxplat.runtime.process.exit_on_hang`).
As the console script, ``jaxplat run montecarlo`` gets one CPU device per core
(:data:`EVERY_CORE_KINDS`; ``--local-devices 1`` for one).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from ..errors import ConfigError, DesignError, Interrupted, NonFiniteError, ProcessLost, UserError
from . import interrupts
from .config import (
    apply_overrides,
    design_from_config,
    get,
    load_config,
    resolved_config,
    validate_config,
)
from .runcmd import PROCESS_OPTIONS, cmd_run, one_line, use_agg

__all__ = ["main", "build_parser", "UserError"]

log = logging.getLogger("jaxplat")


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line on stderr (exit 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        sys.stderr.write(f"jaxplat: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


# --------------------------------------------------------------------------- helpers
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
    h.setFormatter(_Lines())
    log.addHandler(h)
    log.propagate = False


class _Lines(logging.Formatter):
    """``jaxplat: message``; a warning reads ``jaxplat: warning: message`` (told apart from progress)."""

    def format(self, record):
        tag = "warning: " if logging.WARNING <= record.levelno < logging.ERROR else ""
        return f"jaxplat: {tag}{record.getMessage()}"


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


def _int_arg(name: str, value, lo: int, hi: int) -> int:
    """A command-line integer within ``lo..hi`` (else a one-line ConfigError naming the option)."""
    if value is None or isinstance(value, bool) or not lo <= int(value) <= hi:
        raise ConfigError(f"{name} {value}: must be an integer in {lo}..{hi}")
    return int(value)


def _reduced_plant(design, cfg):
    from ..plant.statespace import reduced_plant
    from ..structure.constraints import constraint_map
    from ..structure.frame import mesh

    n = int(get(cfg, "controller.n_modes"))
    n_dof = constraint_map(mesh(design.n_sub)).n_dof
    if n > n_dof:  # never fewer modes than asked for without a word (checked before the work)
        raise ConfigError(f"controller.n_modes = {n}: the design has only {n_dof} modes (n_sub = {design.n_sub}); "
                          "ask for at most that many or refine the mesh (design.n_sub)")
    return reduced_plant(design, n_modes=n)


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
            "paper_design": _is_paper_design(design),
        }
        print(json.dumps(out, allow_nan=False))
        return 0
    if not _is_paper_design(design):  # Table 3 describes the paper's platform only
        print(f"Modal analysis: {m.cmap.n_dof} DOF (n_sub = {design.n_sub}); your design (not the paper's: "
              "no comparison with its Table 3)")
        print(f"{'mode':>4}  {'kind':<10}  {'f (Hz)':>12}")
        print("-" * 30)
        for i in range(n):
            print(f"{i + 1:>4}  {kinds[i]:<10}  {f[i]:>12.4f}")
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


def _is_paper_design(design) -> bool:
    """Whether ``design`` is the paper's (every leaf and static field as ``paper_design``)."""
    import jax
    import numpy as np

    from ..design import paper_design

    ref = paper_design(design.n_sub, beam_theory=design.beam_theory)
    a, ta = jax.tree_util.tree_flatten(design)
    b, tb = jax.tree_util.tree_flatten(ref)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b, strict=True))


def cmd_export(args) -> int:
    import numpy as np

    from .. import io

    if not str(args.out).strip():
        raise UserError("--out '': empty file name")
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
        m, p = int(res.plant.B.shape[1]), int(res.plant.C.shape[0])
        # the performance outputs beside the sensors: z = Cz x (RWA translation, force into the base)
        path = io.save_statespace(
            out, res.plant, noise_psd=_noise_intensity(cfg, q), omega=res.omega, zeta=res.zeta,
            Cz=np.vstack([np.asarray(res.Cz_rwa)[:3], np.asarray(res.Cz_base)]),
            z_names=np.array(["rwa_x", "rwa_y", "rwa_z", "base_fx", "base_fy", "base_fz"]),
            z_units=np.array(["m"] * 3 + ["N"] * 3), input_units=np.array(["V"] * m + ["N"] * q),
            output_units=np.array(["V"] * p))
    else:  # pragma: no cover - argparse restricts choices
        raise UserError(f"unknown export format {fmt!r}")
    log.info("wrote %s", path)
    return 0


def _plot_names(what: str) -> list:
    return {"geometry": ["geometry.png"], "modes": ["geometry.png", "modes.png"], "frf": ["frf.png"]}[what]


def cmd_plot(args) -> int:
    import numpy as np

    from .. import plot

    if not str(args.out).strip():
        raise UserError("--out '': empty directory name")
    out = Path(args.out)
    if out.is_symlink() and not out.exists():
        raise UserError(f"--out {args.out}: a symbolic link to {os.readlink(out)}, which does not exist")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {args.out}: exists and is not a directory")
    names = _plot_names(args.what)
    taken = [n for n in names if os.path.lexists(out / n)]
    if taken and not args.overwrite:
        raise UserError(f"--out {args.out}: {', '.join(taken)} already there; pass --overwrite to replace "
                        f"{'it' if len(taken) == 1 else 'them'}")
    use_agg()
    cfg = _config_from_args(args)
    design = _design(cfg)
    dpi = _int_arg("--dpi", args.dpi, 10, 1200) if args.dpi is not None else int(get(cfg, "output.dpi"))
    figs = []  # every figure is drawn (and every option checked) before the first file is written
    if args.what in ("geometry", "modes"):
        figs.append(("geometry.png", lambda: plot.plot_geometry(design)))
    if args.what == "modes":
        m = _modes(design, args.n_modes)  # checks --n-modes
        figs.append(("modes.png", lambda: plot.plot_modes(design, n=args.n_modes, modes=m)))
    if args.what == "frf":
        from ..control.response import frf

        plant = _reduced_plant(design, cfg).plant
        f_max = float(get(cfg, "disturbance.f_max"))
        freqs = np.geomspace(max(1.0, f_max / 1000.0), f_max, 1500)
        h = np.asarray(frf(plant, freqs, inputs="w"))
        figs.append(("frf.png", lambda: plot.plot_frf(
            freqs, h, labels=[f"sensor {i + 1}" for i in range(h.shape[1])],
            input_labels=["w_x", "w_y", "w_z"][: h.shape[2]] if h.shape[2] <= 3 else None,
            title="Open-loop disturbance-to-sensor FRF", ylabel="|H| (dB re 1 V/N)")))
    drawn = [(name, make()) for name, make in figs]
    out.mkdir(parents=True, exist_ok=True)
    for name, fig in drawn:
        log.info("wrote %s", plot.save(fig, out / name, dpi))
    return 0


def cmd_config(args) -> int:
    cfg = load_config(args.experiment) if args.experiment else validate_config({}, "<defaults>")
    cfg = apply_overrides(cfg, args.set or [])
    if args.schema:
        from .config import kind_of, schema_table

        print(schema_table(kind_of(cfg) if args.experiment else None))
        return 0
    print(json.dumps(resolved_config(cfg), indent=1, allow_nan=False))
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
    common.add_argument("--no-cache", action="store_true",
                        help="do not keep compiled programs between calls (also JAXPLAT_NO_CACHE=1)")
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
    pl.add_argument("--overwrite", action="store_true", help="replace figures already in --out")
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
                   help="montecarlo: check a finished run's design and controller.npz over scatter; rwa: "
                        "over the wheel-speed sweep (shorthand for --set montecarlo.from_run=RUN or "
                        "rwa.from_run=RUN)")
    dist = r.add_argument_group("multi-process run (montecarlo; docs/montecarlo.md)")
    dist.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                      help="join a jax.distributed run whose process 0 listens on HOST:PORT")
    dist.add_argument("--num-processes", metavar="N", default=None, help="processes in the run")
    dist.add_argument("--process-id", metavar="I", default=None,
                      help="this process, 0..N-1; process 0 writes --out, the others write nothing")
    dist.add_argument("--local-devices", metavar="K", default=None,
                      help="CPU devices of this process (jax_num_cpu_devices; also without --coordinator). "
                           "Default of a single-process montecarlo run: one per CPU core; 1 = one device")
    dist.add_argument("--join-timeout", metavar="SECONDS", default=None,
                      help="how long to wait for every process to join (default 300); past it, one line and "
                           "exit 2")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("config", parents=[common], help="print the resolved configuration (or the schema)")
    c.add_argument("experiment", nargs="?", metavar="NAME|FILE.toml")
    c.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], help="override a key")
    c.add_argument("--schema", action="store_true", help="list every valid key instead")
    c.set_defaults(func=cmd_config)
    return p


def main(argv=None) -> int:
    """Entry point of the ``jaxplat`` console script; returns the exit status.

    Called without ``argv`` (the console script, ``python -m jaxplat``), a command that a
    signal ended leaves with ``os._exit(128 + signal)`` once ``run.json`` is final,
    without the interpreter's teardown (:mod:`jaxplat.app.interrupts`); called with ``argv``
    (tests, scripts) it returns that status.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors: answered without importing JAX
        return int(e.code) if isinstance(e.code, int) else (0 if e.code is None else 2)
    with interrupts.signals_end_the_run():
        try:
            code = _main(args, owns_process=argv is None)
        except (Interrupted, KeyboardInterrupt) as e:  # a signal while an error was being reported
            interrupts.acknowledge()
            code = _interrupted(e)
        if argv is None and interrupts.received() is not None and code - 128 in interrupts.SIGNALS:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            os._exit(code)
    return code


def _interrupted(e: BaseException) -> int:
    if isinstance(e, Interrupted):
        interrupts.say(f"jaxplat: {interrupts.LINES.get(e.reason, e.reason)}\n")
        return e.exit_status
    interrupts.say("jaxplat: interrupted\n")
    return 130


#: Experiment kinds whose batched work all goes through run_batched (safe on several CPU
#: devices: it falls back to lax.map batch 1 there), so the console script gives them one CPU
#: device per core.  The others (robust: a vmap inside the objective's gradient) keep one.
EVERY_CORE_KINDS = ("montecarlo",)


def _peek_kind(spec) -> str | None:
    """``experiment.kind`` of a built-in name or a TOML/JSON file, read without JAX
    (``None`` when it cannot be read: the real load reports that)."""
    from .config import KINDS, MAX_CONFIG_BYTES

    path = Path(str(spec))
    try:
        if not path.is_file():
            return str(spec) if path.parent == Path(".") and path.suffix == "" and path.name in KINDS else None
        if path.stat().st_size > MAX_CONFIG_BYTES:
            return None
        text = path.read_text(encoding="utf-8")
        if path.suffix == ".json":
            cfg = json.loads(text)
        else:
            import tomllib

            cfg = tomllib.loads(text)
        kind = cfg.get("experiment", {}).get("kind", "paper")
        return kind if isinstance(kind, str) else None
    except Exception:  # unreadable, not TOML: load_config says why, with one line
        return None


def _cpu_devices_for(args) -> str | None:
    """``"cores"`` for a single-process ``jaxplat run`` of an :data:`EVERY_CORE_KINDS` experiment
    without ``--local-devices`` (which chooses the count itself; ``--local-devices 1``: one device)."""
    if getattr(args, "func", None) is not cmd_run or any(getattr(args, k, None) is not None
                                                         for k in PROCESS_OPTIONS):
        return None
    return "cores" if _peek_kind(args.experiment) in EVERY_CORE_KINDS else None


def _main(args, owns_process: bool = False) -> int:
    """Run the parsed command.  ``owns_process`` (the console script, ``python -m jaxplat``):
    this process is the command's alone, so a Monte Carlo run gets one CPU device per core;
    called from Python (tests, scripts), the device count stays the caller's."""
    import jax

    from ..runtime import xla as xla_runtime

    jax.config.update("jax_enable_x64", True)
    if xla_runtime.intra_op_threads() is None:  # before JAX's CPU backend starts (docs/batching.md)
        xla_runtime.configure(cpu_devices=_cpu_devices_for(args) if owns_process else None)
    _setup_logging(args)
    from ..runtime.cache import compilation_cache
    from ..runtime.process import exit_on_hang

    try:
        if not any(getattr(args, k, None) is not None for k in PROCESS_OPTIONS):
            xla_runtime.start_backend()  # JAX_PLATFORMS, XLA_FLAGS: one line (a run that joins starts it there)
        with exit_on_hang(), compilation_cache(not getattr(args, "no_cache", False)):
            return int(args.func(args) or 0)
    except BaseException as e:
        code = _report(e, args)
        if owns_process and isinstance(e, ProcessLost):  # (its line is flushed) JAX's shutdown would abort
            os._exit(code)
        return code


def _report(e: BaseException, args) -> int:
    """The exit status of a command that raised ``e``, after its one line on stderr."""
    sig = interrupts.unacknowledged()
    if isinstance(e, (Interrupted, KeyboardInterrupt)) or sig is not None:
        interrupts.acknowledge()  # (a signal whose exception came back as another one counts as the signal)
        return _interrupted(e if isinstance(e, (Interrupted, KeyboardInterrupt)) else Interrupted(sig))
    if isinstance(e, (ConfigError, DesignError, NonFiniteError, UserError, OSError)):
        if getattr(args, "verbose", 0) or getattr(args, "debug", False):
            log.debug("traceback", exc_info=True)
        interrupts.say(f"jaxplat: error: {one_line(e)}\n")
        return 2
    if not isinstance(e, Exception):  # SystemExit, GeneratorExit
        raise e
    if getattr(args, "debug", False):  # an internal error: one line, status 1 (traceback with --debug)
        import traceback

        traceback.print_exception(e)
    interrupts.say(f"jaxplat: internal error: {type(e).__name__}: {one_line(e)} "
                   "(please report it; --debug shows the traceback)\n")
    return 1


if __name__ == "__main__":
    sys.exit(main())
