"""What every study does with its configuration and its output directory."""

from __future__ import annotations

import json
from pathlib import Path

from ... import io
from ...paper import PaperProblem, paper_pof_design, paper_problem
from .. import config as cfgmod

__all__ = ["problem_from_config", "paper_controller", "write_json", "check_simulation_length",
           "history_undefined"]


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
    :data:`jaxplat.studies.fields.MAX_SIM_SAMPLES` output samples at the resolved ``tau``
    (``tau = "auto"`` with a large ``controller.samples_per_period``)."""
    from ..errors import ConfigError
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
