"""What every study does with its configuration and its output directory."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import time
from pathlib import Path

from ... import io
from ...design import PIEZO_BEAMS
from ...paper import PaperProblem, paper_pof_design, paper_problem
from .. import config as cfgmod

__all__ = ["load_run_controller", "problem_from_config", "paper_controller", "write_json", "log", "timed", "checked_gradient", "study_output",
           "check_simulation_length", "history_undefined", "launch_lock"]

#: The package's logger (the CLI configures its handler).
log = logging.getLogger("jaxplat")


def launch_lock(cfg: dict, auto: bool) -> bool:
    """``launch.lock`` of a configuration, ``auto`` standing for the study's own default."""
    v = cfgmod.get(cfg, "launch.lock")
    return bool(auto) if v == "auto" else bool(v)


def problem_from_config(cfg: dict, design=None) -> tuple:
    """``(design, PaperProblem)`` of a configuration: the paper run's plant, sampling, weights
    and disturbance (the one place that reads ``[controller]`` and ``[disturbance]``)."""
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    design = cfgmod.design_from_config(cfg) if design is None else design
    prob = paper_problem(
        design, n_modes=get("controller.n_modes"), tau=get("controller.tau"), N=get("controller.N"),
        samples_per_period=get("controller.samples_per_period"), Q=get("controller.Q"),
        R=get("controller.R"), rms=get("disturbance.rms"), f_max=get("disturbance.f_max"))
    return design, prob


def check_simulation_length(seconds: float, tau: float, seconds_key: str) -> None:
    """Refuse (before the work) a time simulation of more than
    :data:`jaxplat.app.studies.fields.MAX_SIM_SAMPLES` output samples at the resolved ``tau``
    (``tau = "auto"`` with a large ``controller.samples_per_period``)."""
    from ...errors import ConfigError
    from .fields import MAX_SIM_SAMPLES

    n = float(seconds) / float(tau)
    if n > MAX_SIM_SAMPLES:
        raise ConfigError(f"{seconds_key} = {float(seconds):g} s at tau = {float(tau):.4g} s (controller.tau, "
                          f"controller.samples_per_period) is {n:.3g} output samples of time simulation (at most "
                          f"{MAX_SIM_SAMPLES:.0e}): shorten it or sample slower")


def paper_controller(cfg: dict, prob: PaperProblem, R_scale: float = 1.0):
    """The paper's POF design on ``prob`` with the configuration's step count and learning rate."""
    return paper_pof_design(prob, R_scale, cfgmod.get(cfg, "controller.steps"),
                            cfgmod.get(cfg, "controller.learning_rate"))


def write_json(path, obj, indent: int = 2, undefined: dict | None = None) -> Path:
    """Write ``obj`` as strict JSON, atomically.

    A non-finite number is written as ``null`` only under a declared ``undefined``
    prefix (``{key path prefix: reason}``; listed with its reason in ``obj["undefined"]``);
    anything else non-finite raises :class:`~jaxplat.errors.NonFiniteError`
    (:func:`jaxplat.io.strict_json`), so a run never reports ``ok`` over hidden NaNs.
    """
    clean = io.strict_json(obj, undefined, name=Path(path).stem)
    return io.write_text(path, json.dumps(clean, indent=indent, allow_nan=False) + "\n")


def history_undefined(history: dict) -> dict:
    """``undefined`` reasons of an optimiser history (``history.json``): a step whose merit or
    objective is not finite (an unstable loop) is rejected and its step halved
    (docs/optimize.md), so its non-finite entries are written as ``null`` with this reason."""
    why = "a rejected step: its merit is not finite (unstable loop), so the step was halved (docs/optimize.md)"
    return {k: why for k in history}


@contextlib.contextmanager
def timed(timings: dict, key: str):
    """Record the wall time of the block, s, as ``timings[key]`` (the studies' ``timings``)."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[key] = time.perf_counter() - t0


def checked_gradient(enabled: bool, timings: dict, label: str, check):
    """The finite-difference check of a study's final gradient: ``check()`` (a report with
    ``max_rel_error`` and ``n_entries``), timed as ``gradient_check_s`` and logged; None
    when not ``enabled``."""
    if not enabled:
        return None
    with timed(timings, "gradient_check_s"):
        grad = check()
    log.info("%s: max relative error %.2e over %d entries", label, grad["max_rel_error"], grad["n_entries"])
    return grad


def study_output(cfg: dict, out_dir, quiet: bool, section: str):
    """``(out, get, bar_quiet)`` of a study's run: the output directory (created), ``get(key)``
    (:func:`jaxplat.app.config.get` on ``cfg``) and whether its progress bar is off
    (``quiet`` or ``SECTION.progress = false``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def get(key):
        return cfgmod.get(cfg, key)

    return out, get, bool(quiet or not get(f"{section}.progress"))


def load_run_controller(run_dir, key: str = "montecarlo.from_run") -> dict:
    """A finished ``jaxplat run controllers`` or ``jaxplat run robust`` directory: its configuration,
    design and controller (a robust run: its optimised ``design.json``).  ``key``: the setting that
    named it (in every message).

    Returns:
        dict ``cfg`` (the run's resolved configuration), ``design`` (with its layout and the
        evaluation's modal damping), ``comp`` (``controller.npz`` as it runs: the delay
        inside), ``delay_inside`` (fast steps), ``settings`` (the evaluation plant's
        ``modal_zeta``, ``aa_order``, ``aa_cut_hz``, ``delay_steps``, ``sensor``, ``charge_gain``).

    Raises:
        ConfigError: not such a directory, another kind of run, or an unreadable controller.
    """
    import jax.numpy as jnp

    from ...control.compensator import Compensator

    rd = Path(run_dir)
    where = f"{key} = {str(run_dir)!r}"
    for name in ("config.json", "controller.npz"):
        if not (rd / name).is_file():
            raise cfgmod.ConfigError(f"{where}: no {name} there (expected a finished 'jaxplat run controllers' "
                                     "directory)")
    run_cfg = cfgmod.load_config(str(rd / "config.json"))
    kind = cfgmod.get(run_cfg, "experiment.kind")
    if kind not in ("controllers", "robust"):
        raise cfgmod.ConfigError(f"{where}: a {kind!r} run; --from takes a 'controllers' or a 'robust' run")
    if kind == "robust" and not (rd / "design.json").is_file():
        raise cfgmod.ConfigError(f"{where}: no design.json there (a finished 'jaxplat run robust' writes one)")
    rget = lambda k: cfgmod.get(run_cfg, k)  # noqa: E731
    if kind == "robust":  # the optimised design (its layout inside), the robust problem's loop settings
        d = io.load_design(rd / "design.json")
    else:
        d = cfgmod.design_from_config(run_cfg, str(rd / "config.json"))
        d = dataclasses.replace(d, piezo=dataclasses.replace(d.piezo, layout=rget("controllers.layout")))
    if tuple(d.piezo.beams) != PIEZO_BEAMS:
        raise cfgmod.ConfigError(f"{where}: design.json: piezo.beams = {list(d.piezo.beams)}; a run's platform has "
                                 f"the {len(PIEZO_BEAMS)} pairs on beams {list(PIEZO_BEAMS)}")
    what = f"{where}: controller.npz"
    arrs, inside = io.controller_from_arrays(io.read_npz(rd / "controller.npz", io.CONTROLLER_SPEC, what),
                                             len(d.piezo.beams), what)
    comp = Compensator(Ac=jnp.asarray(arrs["Ac"]), Bc=jnp.asarray(arrs["Bc"]), Cc=jnp.asarray(arrs["Cc"]),
                       Dc=jnp.asarray(arrs["Dc"]), tau=jnp.asarray(arrs["tau"]))
    sec = kind  # the two studies name the loop settings alike, each in its own section
    settings = dict(modal_zeta=float(rget(f"{sec}.modal_zeta")), aa_order=int(rget(f"{sec}.aa_order")),
                    aa_cut_hz=float(rget(f"{sec}.aa_cut_hz")), delay_steps=int(rget(f"{sec}.delay_steps")),
                    sensor=rget(f"{sec}.sensor"), charge_gain=float(rget(f"{sec}.charge_gain")))
    from ...plant.evalplant import realistic_design

    return dict(cfg=run_cfg, design=realistic_design(d, settings["modal_zeta"]), comp=comp, delay_inside=inside,
                settings=settings)
