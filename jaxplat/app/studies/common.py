"""What every study does with its configuration and its output directory."""

from __future__ import annotations

import contextlib
import json
import logging
import time
from pathlib import Path

from ... import io
from ...paper import PaperProblem, paper_pof_design, paper_problem
from .. import config as cfgmod

__all__ = ["problem_from_config", "paper_controller", "write_json", "log", "timed", "checked_gradient", "study_output",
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
