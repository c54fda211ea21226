"""One (scattered) platform on the realistic plant with any compensator (pure, vmappable).

The single implementation of "evaluate a platform on the realistic plant", shared by the
robust problem (:func:`jaxplat.optim.robust.sample_evaluate`, PPF bank) and the Monte
Carlo study on the evaluation plant (:func:`jaxplat.montecarlo.evaluate_realistic`, the
paper's POF)::

    design --projected_plant (every mode, projected form)--> full model
        --evaluation_plant_from_model (first n_modes, static correction of the rest,
          AA filter, current or charge sensor)--> EvalPlant
        --sample_fast (fixed squarings)--> FastSystem
        compensator --delay_compensator--> loop_response (closed; open with zero gains)
        decay rates of the one-period monodromy at 1x and at gain_margin x the gains

docs/realistic_loop.md has the physics.  :func:`realistic_loop` chooses the static
settings (mode count, squarings) from a concrete nominal design.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .control.compensator import Compensator, delay_compensator, scale_compensator
from .control.controllers import dvf_compensator
from .control.loop import LoopResult, closed_loop_periodic, loop_response, sample_fast
from .control.sampling import FastSystem, balanced_monodromy, squarings_for
from .design import static_field
from .errors import ConfigError
from .kernels.numerics import decay_rates
from .plant.evalplant import (
    CHARGE_GAIN,
    EvalPlant,
    charge_ratio,
    evaluation_plant_from_model,
)
from .plant.statespace import ReducedModel, projected_plant, wheel_plant
from .structure.constraints import constraint_map
from .structure.frame import mesh
from .structure.modal import cluster_safe_count

__all__ = ["INPUTS", "RealisticLoop", "RealisticResponse", "RealisticPlant", "realistic_loop", "realistic_plant",
           "realistic_response", "realistic_margins", "wide_margin_decays", "loop_decay", "n_dof"]



def n_dof(n_sub: int = 1) -> int:
    """Number of constrained DOF (= modes) of the FE model: 6 per free node + the RWA's 6."""
    return int(constraint_map(mesh(n_sub)).n_dof)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RealisticLoop:
    """Settings of the realistic evaluation (``W`` a leaf, the rest static).

    Attributes:
        W: (q, q) disturbance intensity of the white noise into the band-limit filter, N^2 s.
        tau, N: output period (s) and fast sub-steps per period.
        n_all: modes computed (every constrained DOF); n_modes: modes kept exactly (the
            others through their static correction).
        squarings: squarings of the fast-rate exponential (:func:`jaxplat.control.loop.sample_fast`).
        aa_order, aa_cut_hz: AA filter per sensor.  delay_steps: computation delay (fast steps).
        f_band: band edge of the disturbance, Hz.  gain_margin: the gain factor of the
            second decay rate.  sensor: ``"current"`` | ``"charge"``; charge_gain: V/C.
    """

    W: jax.Array
    tau: float = static_field(1e-4)
    N: int = static_field(4)
    n_all: int = static_field(102)
    n_modes: int = static_field(102)
    squarings: int = static_field(8)
    aa_order: int = static_field(2)
    aa_cut_hz: float = static_field(2000.0)
    delay_steps: int = static_field(1)
    f_band: float = static_field(1000.0)
    gain_margin: float = static_field(2.0)
    sensor: str = static_field("current")
    charge_gain: float = static_field(CHARGE_GAIN)


class RealisticResponse(NamedTuple):
    """What :func:`realistic_response` computed (the plant pieces are for further use).

    ``closed``/``open`` are :class:`~jaxplat.control.loop.LoopResult` (``open`` is None unless
    asked for); ``decay``/``decay_2x`` the decay rates (1/s) of every eigenvalue of the
    one-period monodromy at 1x and ``gain_margin`` x the gains; ``comp`` the delayed
    compensator that was evaluated.
    """

    full: ReducedModel
    ev: EvalPlant
    fs: FastSystem
    comp: Compensator
    closed: LoopResult
    open: LoopResult | None
    decay: jax.Array
    decay_2x: jax.Array


class RealisticPlant(NamedTuple):
    """The plant stages of one platform (:func:`realistic_plant`)."""

    full: ReducedModel
    ev: EvalPlant
    fs: FastSystem


#: Disturbance inputs of :func:`realistic_plant`: the band-limited random forces at node 1, or the
#: six force and torque inputs at node 1 that a reaction wheel drives (harmonics, no shaping filter).
INPUTS = ("forces", "wheel")


def realistic_plant(design, loop: RealisticLoop, noise: str = "continuous", inputs: str = "forces") -> RealisticPlant:
    """``design``'s realistic plant: every mode, the evaluation plant of ``loop``, sampled at ``tau / N``.

    The one chain from a design to the :class:`~jaxplat.control.sampling.FastSystem` that
    :func:`realistic_response`, :func:`realistic_margins`, the synthesis in the robust
    problem (:func:`jaxplat.optim.robust.h2_compensator`) and the wheel sweep
    (:func:`jaxplat.rwa.loop_sweep`) evaluate or design on.
    ``noise``: as :func:`jaxplat.control.loop.sample_fast` (``"none"``: the dynamics only).
    ``inputs``: one of :data:`INPUTS`; ``"wheel"``: ``E`` (n, 6) of
    :func:`jaxplat.plant.statespace.wheel_plant`, sampled without the shaping filter and
    without noise (the sweep's harmonics drive it).
    """
    if inputs not in INPUTS:
        raise ConfigError(f"inputs must be one of {INPUTS}, got {inputs!r}")
    full = projected_plant(design, loop.n_all, form="projected")
    if inputs == "wheel":
        full = dataclasses.replace(full, plant=wheel_plant(full, design.n_sub))
    ratio = charge_ratio(design, loop.charge_gain) if loop.sensor == "charge" else None
    ev = evaluation_plant_from_model(full, loop.n_modes, loop.aa_order, loop.aa_cut_hz, sensor=loop.sensor,
                                     ratio=ratio)
    if inputs == "wheel":
        fs = sample_fast(ev, loop.tau, loop.N, jnp.zeros((6, 6), dtype=ev.plant.A.dtype), shaped=False,
                         k=loop.squarings, noise="none")
    else:
        fs = sample_fast(ev, loop.tau, loop.N, loop.W, f_band=loop.f_band, k=loop.squarings, noise=noise)
    return RealisticPlant(full=full, ev=ev, fs=fs)


def realistic_response(design, comp: Compensator, loop: RealisticLoop, with_open: bool = False) -> RealisticResponse:
    """Evaluate the (undelayed) compensator ``comp`` on ``design``'s realistic plant (module docstring).

    Pure and vmappable over ``design`` (the damping model is ``design.damping``: pass a
    modal-damping design, e.g. :func:`jaxplat.plant.evalplant.realistic_design`).
    """
    full, ev, fs = realistic_plant(design, loop)
    c = delay_compensator(comp, loop.delay_steps)
    closed = loop_response(fs, c)
    d1, d2 = _decays(fs, c, loop)
    # the open loop is the plant alone (a stateless zero gain): with the compensator's
    # output merely scaled to 0, an unstable compensator (the robust LQGs have a few
    # unstable poles) would make the reference loop "unstable" though no signal couples
    op = loop_response(fs, dvf_compensator(0.0, loop.tau, loop.N, m=fs.Gamma.shape[1])) if with_open else None
    return RealisticResponse(full=full, ev=ev, fs=fs, comp=c, closed=closed, open=op, decay=d1, decay_2x=d2)


def loop_decay(fs: FastSystem, c: Compensator, tau):
    """Decay rates (1/s) of every eigenvalue of the one-period monodromy of ``fs`` with the
    (delayed) compensator ``c``; computed in the sampling's balanced coordinates (same
    values, entries O(omega Delta) instead of spanning 16 orders of magnitude)."""
    return decay_rates(balanced_monodromy(fs, closed_loop_periodic(fs, c)[1]), tau)


def wide_margin_decays(fs: FastSystem, comp: Compensator, loop: RealisticLoop, low: float = 0.5,
                       extra_delay: int = 1):
    """Decay rates (1/s) of the loop of the *undelayed* ``comp`` at ``low`` x the gains and, at
    1x, with ``extra_delay`` more fast steps of computation delay than ``loop.delay_steps``.

    With :func:`realistic_response`'s 1x and ``gain_margin`` x these are the checks of a
    controller with unstable poles (an LQG), for which a gain *reduction* or a late sample
    can be what destabilises the loop.
    """
    c = delay_compensator(comp, loop.delay_steps)
    return (loop_decay(fs, scale_compensator(c, low), loop.tau),
            loop_decay(fs, delay_compensator(comp, loop.delay_steps + int(extra_delay)), loop.tau))


def _decays(fs, c, loop):
    return loop_decay(fs, c, loop.tau), loop_decay(fs, scale_compensator(c, loop.gain_margin), loop.tau)


def realistic_margins(design, comp: Compensator, loop: RealisticLoop):
    """Decay rates (1/s) of the closed loop at 1x and ``gain_margin`` x the gains only.

    The dynamics of :func:`realistic_response` without the noise (``sample_fast(...,
    noise="none")``) and without the covariance: the cheap stability-margin check,
    e.g. on the plant with every mode (``loop.n_modes == loop.n_all``).
    """
    fs = realistic_plant(design, loop, noise="none").fs
    return _decays(fs, delay_compensator(comp, loop.delay_steps), loop)


def realistic_loop(design, *, tau: float, N: int, W, f_max_hz: float = 8000.0, aa_order: int = 2,
                   aa_cut_hz: float = 2000.0, delay_steps: int = 1, f_band: float = 1000.0,
                   gain_margin: float = 2.0, sensor: str = "current", charge_gain: float = CHARGE_GAIN,
                   spare_squarings: int = 2) -> RealisticLoop:
    """The :class:`RealisticLoop` of a concrete nominal ``design`` (its damping as it will be evaluated).

    Keeps the modes below ``f_max_hz`` (rounded up to whole clusters,
    :func:`jaxplat.structure.modal.cluster_safe_count`); the squarings are those of the nominal
    plant plus ``spare_squarings`` (scatter moves the highest mode).
    """
    n_all = n_dof(design.n_sub)
    full = projected_plant(design, n_all, form="projected")
    f = np.sqrt(np.maximum(np.asarray(full.omega2), 0.0)) / (2 * np.pi)
    r = min(cluster_safe_count(np.asarray(full.omega2), max(int(np.sum(f < f_max_hz)), 1)), n_all)
    ratio = charge_ratio(design, charge_gain) if sensor == "charge" else None
    ev = evaluation_plant_from_model(full, r, aa_order, aa_cut_hz, sensor=sensor, ratio=ratio)
    k = squarings_for(ev.plant.A, ev.scale, float(tau) / int(N)) + int(spare_squarings)
    return RealisticLoop(W=jnp.asarray(W, dtype=full.omega.dtype), tau=float(tau), N=int(N), n_all=int(n_all),
                         n_modes=int(r), squarings=int(k), aa_order=int(aa_order), aa_cut_hz=float(aa_cut_hz),
                         delay_steps=int(delay_steps), f_band=float(f_band), gain_margin=float(gain_margin),
                         sensor=str(sensor), charge_gain=float(charge_gain))
