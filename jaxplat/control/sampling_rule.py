"""The sampling rule: choosing and checking ``(tau, N)`` for periodic output feedback (Sec. 5.1).

Concrete (NumPy) checks on a plant and its sampling:

* :func:`controllability_index` -- of ``(Phi, Gamma)``: POF needs ``N`` at least this;
* :func:`pathological_sampling` -> :class:`SamplingReport` -- eigenvalue pairs of ``A``
  that the output sampling folds onto each other;
* :func:`check_sampling` -- both, raising :class:`~jaxplat.errors.SamplingError`;
* :func:`choose_tau_N` and :func:`resolve_sampling` -- the one sampling rule of the
  package (the paper run, the optimiser and the Monte Carlo use it).

The sampled systems themselves are :mod:`jaxplat.control.sampling`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..errors import SamplingError
from ..plant.statespace import Plant
from .sampling import sample

__all__ = ["controllability_index", "SamplingReport", "pathological_sampling", "check_sampling", "choose_tau_N",
           "resolve_sampling"]


def _rank(mat, rtol):
    s = np.linalg.svd(mat, compute_uv=False)
    if s.size == 0 or s[0] == 0.0:
        return 0
    return int(np.sum(s > rtol * s[0]))


def controllability_index(Phi, Gamma, rtol: float = 1e-10, *, scale_states: bool = True):
    """Controllability index of the pair ``(Phi, Gamma)`` (concrete NumPy computation).

    The smallest ``nu`` with ``rank [Gamma, Phi Gamma, ..., Phi^{nu-1} Gamma] = n``.

    Ranks are numerical: singular values below ``rtol`` times the largest count as
    zero.  With ``scale_states`` (default) each state row of the Krylov matrix is first
    divided by its largest entry over ``n`` blocks, so that states in very different
    units (modal displacements ~1e-9 next to rates ~1e-6) do not hide each other;
    rank is invariant to that diagonal similarity in exact arithmetic.

    Args:
        Phi: (n, n) state matrix.
        Gamma: (n, m) input matrix.
        rtol: relative singular-value tolerance.
        scale_states: equilibrate the state rows before the rank tests.

    Returns:
        ``nu`` (int), ``1 <= nu <= n``.

    Raises:
        ValueError: if the pair is (numerically) uncontrollable, i.e. the rank stays
            below ``n`` after ``n`` blocks.
    """
    phi = np.asarray(Phi, dtype=float)
    gam = np.asarray(Gamma, dtype=float)
    n = phi.shape[0]
    blocks = [gam]
    for _ in range(n - 1):
        blocks.append(phi @ blocks[-1])
    krylov = np.concatenate(blocks, axis=1)
    if scale_states:
        row = np.max(np.abs(krylov), axis=1)
        row = np.where(row > 0, row, 1.0)
        krylov = krylov / row[:, None]
    m = gam.shape[1]
    for nu in range(1, n + 1):
        if _rank(krylov[:, : nu * m], rtol) == n:
            return nu
    raise SamplingError(
        f"(Phi, Gamma) is not controllable: rank of the controllability matrix is "
        f"{_rank(krylov, rtol)} < n={n} (rtol={rtol})"
    )


class SamplingReport(NamedTuple):
    """Result of :func:`pathological_sampling`.

    Attributes:
        pathological: True if some pair of distinct eigenvalues maps onto (nearly)
            the same sampled eigenvalue.
        pairs: tuple of ``(i, j, k)`` index pairs (into ``eigvals``) and the integer
            ``k`` with ``Im(lambda_i - lambda_j) ~= 2 pi k / tau``.
        eigvals: (n,) continuous eigenvalues, 1/s.
        margin: smallest relative distance between sampled eigenvalues of distinct
            continuous eigenvalues (``inf`` when none); ``pathological`` is
            ``margin <= rtol``.
    """

    pathological: bool
    pairs: tuple
    eigvals: np.ndarray
    margin: float


def pathological_sampling(A, tau, rtol: float = 1e-6) -> SamplingReport:
    """Check for pathological sampling of ``A`` at period ``tau`` (concrete NumPy).

    Sampling is pathological (Kalman, Ho and Narendra) when two distinct eigenvalues
    ``lambda_i != lambda_j`` with equal real parts satisfy
    ``Im(lambda_i - lambda_j) = 2 pi k / tau`` for a non-zero integer ``k``: then
    ``e^{lambda_i tau} = e^{lambda_j tau}`` and the sampled system can lose
    controllability/observability.  Tested directly on the sampled eigenvalues:
    a pair is flagged when ``|e^{lambda_i tau} - e^{lambda_j tau}| <=
    rtol * max |e^{lambda tau}|`` although ``|lambda_i - lambda_j| > rtol * max|lambda|``
    (this contains the equal-real-part condition, with tolerance).  For lightly
    damped modes ``lambda = -zeta w +- i w_d`` the conjugate pair is pathological at
    ``tau = k pi / w_d`` (multiples of half a period).  Sampling faster than the
    Nyquist rate of the fastest mode, ``tau < pi / max|Im lambda|``, can never be
    pathological, because then ``|Im(lambda_i - lambda_j)| tau < 2 pi``.

    Args:
        A: (n, n) continuous state matrix, 1/s.
        tau: sampling period, s.
        rtol: relative tolerance.

    Returns:
        :class:`SamplingReport`.
    """
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    tau = float(tau)
    z = np.exp(lam * tau)
    zscale = max(float(np.max(np.abs(z))), np.finfo(float).tiny)
    lscale = max(float(np.max(np.abs(lam))), np.finfo(float).tiny)
    pairs = []
    margin = math.inf
    for i in range(lam.size):
        for j in range(i + 1, lam.size):
            if abs(lam[i] - lam[j]) <= rtol * lscale:
                continue  # a repeated eigenvalue, not a sampling artefact
            d = abs(z[i] - z[j]) / zscale
            margin = min(margin, d)
            if d <= rtol:
                k = int(round((lam[i].imag - lam[j].imag) * tau / (2 * np.pi)))
                pairs.append((i, j, k))
    return SamplingReport(bool(pairs), tuple(pairs), lam, margin)


def _required_index(plant, tau, N, rank_rtol):
    """(max, index of (Phi, Gamma), index of (Phi_tau, Gamma)) at Delta = tau / N."""
    sys = sample(plant, tau, N)
    gam = np.asarray(sys.Gamma)
    nu_delta = controllability_index(np.asarray(sys.Phi), gam, rank_rtol)
    nu_tau = controllability_index(np.asarray(sys.Phi_tau), gam, rank_rtol)
    return max(nu_delta, nu_tau), nu_delta, nu_tau


def check_sampling(plant: Plant, tau, N: int, *, rtol: float = 1e-6, rank_rtol: float = 1e-10):
    """Validate ``(tau, N)`` for periodic output feedback; raise ``ValueError`` if bad.

    Checks (paper Sec. 5.1; Werner & Furuta, periodic output feedback):

    1. ``tau > 0`` and ``N >= 1`` an integer.
    2. ``tau`` is not pathological for ``A`` (:func:`pathological_sampling`); this also
       covers ``Delta = tau / N`` (a pathological ``Delta`` is pathological for ``tau``).
    3. ``N >= nu``, the controllability index.  The paper asks for N at least the
       index of ``(Phi_tau, Gamma)``; the lifted matrix
       ``Gamma_lift = [Phi^{N-1} Gamma ... Gamma]`` has full row rank exactly when
       ``N`` is at least the index of ``(Phi, Gamma)``.  Both are required (they
       coincide for non-pathological sampling of a generic plant).

    Args:
        plant: continuous plant.
        tau: output-sampling period, s (concrete).
        N: sub-intervals per tau.
        rtol: tolerance of the pathological-sampling test.
        rank_rtol: singular-value tolerance of the controllability-index test.

    Returns:
        ``nu``, the controllability index required (int).

    Raises:
        ValueError: naming ``tau`` or ``N`` and the offending value.
    """
    tau = float(tau)
    if not (tau > 0.0 and math.isfinite(tau)):
        raise SamplingError(f"tau must be a positive finite period, got tau={tau!r}")
    if int(N) != N or N < 1:
        raise SamplingError(f"N must be a positive integer, got N={N!r}")
    N = int(N)
    rep = pathological_sampling(plant.A, tau, rtol)
    if rep.pathological and rep.pairs[0][2] == 0:  # no aliasing: e^{lambda tau} equal to rounding
        i, j, _ = rep.pairs[0]
        raise SamplingError(
            f"tau={tau:.6g} s is too short for this plant: the sampled eigenvalues exp(lambda tau) of "
            f"{rep.eigvals[i]:.6g} and {rep.eigvals[j]:.6g} are equal to rounding (max |lambda| tau = "
            f"{float(np.max(np.abs(rep.eigvals))) * tau:.3g}); choose a longer tau"
        )
    if rep.pathological:
        i, j, k = rep.pairs[0]
        raise SamplingError(
            f"tau={tau:.6g} s is pathological: eigenvalues {rep.eigvals[i]:.6g} and "
            f"{rep.eigvals[j]:.6g} differ by 2*pi*{k}/tau in their imaginary parts, so "
            f"the tau system loses controllability/observability; choose another tau"
        )
    nu, nu_delta, nu_tau = _required_index(plant, tau, N, rank_rtol)
    if N < nu:
        raise SamplingError(
            f"N={N} is below the controllability index nu={nu} of the sampled plant "
            f"(tau={tau:.6g} s; index of (Phi, Gamma) = {nu_delta}, of (Phi_tau, Gamma) = "
            f"{nu_tau}); the lifted input matrix cannot have full row rank: use N >= {nu}"
        )
    return nu


def choose_tau_N(
    plant: Plant,
    *,
    samples_per_period: float = 10.0,
    n_min: int = 4,
    omega_max: float | None = None,
    rank_rtol: float = 1e-10,
):
    """Choose the output-sampling period ``tau`` and the number of sub-intervals ``N``.

    Rule:

    * ``tau = 2 pi / (samples_per_period * omega_max)``, where ``omega_max`` is the
      largest damped frequency ``max |Im lambda(A)|`` of the retained modes (rad/s),
      i.e. the fastest retained mode is seen by ``samples_per_period`` (default 10)
      output samples per period.  Any value above 2 is beyond the Nyquist rate of
      every retained mode, which also makes the sampling non-pathological
      (``|Im(lambda_i - lambda_j)| tau <= 2 omega_max tau < 2 pi``); 10 leaves room for
      the phase lag of the hold and keeps ``||A Delta||`` small for ``expm``.
    * ``N = max(nu, n_min)`` with ``nu`` the controllability index of the sampled plant
      (:func:`check_sampling`) and ``n_min`` (default 4) a floor that gives the design
      some gain freedom beyond the bare minimum; ``nu`` is re-evaluated at the final
      ``Delta = tau / N``.

    Args:
        plant: continuous plant (concrete arrays).
        samples_per_period: output samples per period of the fastest retained mode (> 2).
        n_min: smallest N returned.
        omega_max: override the fastest frequency, rad/s.
        rank_rtol: rank tolerance of the controllability test.

    Returns:
        ``(tau, N)``: period in seconds (float) and sub-interval count (int).

    Raises:
        ValueError: if ``samples_per_period <= 2``, the plant has no oscillatory or
            real dynamics to set a time scale, or it is uncontrollable.
    """
    if samples_per_period <= 2.0:
        raise SamplingError(
            f"samples_per_period={samples_per_period} must exceed 2 (Nyquist of the fastest mode)"
        )
    lam = np.linalg.eigvals(np.asarray(plant.A, dtype=float))
    if omega_max is None:
        omega_max = float(np.max(np.abs(lam.imag)))
        if omega_max == 0.0:
            omega_max = float(np.max(np.abs(lam)))
    if not omega_max > 0.0:
        raise SamplingError("cannot set a time scale: A has only zero eigenvalues; pass omega_max")
    tau = 2.0 * np.pi / (samples_per_period * omega_max)
    N = max(int(n_min), 1)
    for _ in range(plant.A.shape[0] + 1):
        nu = _required_index(plant, tau, N, rank_rtol)[0]
        if N >= nu:
            check_sampling(plant, tau, N, rank_rtol=rank_rtol)
            return float(tau), int(N)
        N = nu
    raise SamplingError(f"could not find N for tau={tau:.6g} s")  # pragma: no cover


def resolve_sampling(plant: Plant, tau="auto", N="auto", samples_per_period: float = 40.0):
    """The paper run's sampling rule: ``(tau, N)`` with ``"auto"`` entries resolved.

    ``"auto"`` uses :func:`choose_tau_N` on ``plant`` (the 6-mode design model) with
    ``samples_per_period`` (default 40: the output Nyquist frequency, 3.9 kHz for the
    paper design, lies above every mode of the 2 kHz spillover plant); the result is
    checked with :func:`check_sampling`.  The one sampling rule of the package (the
    paper run, the optimiser and the Monte Carlo use it).

    Returns:
        ``(tau, N)``: seconds (float) and sub-intervals (int).
    """
    if tau == "auto" or N == "auto":
        t_auto, n_auto = choose_tau_N(plant, samples_per_period=samples_per_period)
        tau = t_auto if tau == "auto" else float(tau)
        N = n_auto if N == "auto" else int(N)
    check_sampling(plant, tau, N)
    return float(tau), int(N)
