"""Sampled-data models for periodic output feedback (paper Sec. 5.1, Eq. 48-54).

The continuous plant ``x' = A x + B u + E w``, ``y = C x`` (:class:`jaxplat.plant.statespace.Plant`)
is sampled in two ways (paper Eq. 51-53):

* the **Delta system** at the fast rate ``Delta = tau / N`` with a zero-order hold on
  ``u`` (and on ``w``) over each sub-interval:
  ``x(k+1) = Phi x(k) + Gamma u(k) + Gamma_w w(k)``;
* the **tau system** at the output-sampling rate ``tau``:
  ``x(k tau + tau) = Phi^N x(k tau) + Gamma_lift U(k tau)`` with the lifted input
  ``U = [u_0; u_1; ...; u_{N-1}]`` (one held value per sub-interval) and
  ``Gamma_lift = [Phi^{N-1} Gamma, ..., Phi Gamma, Gamma]`` (Eq. 53, the paper's
  ``Gamma_tau``).  With the input held over the whole of ``tau`` the input matrix is
  ``Gamma_tau = sum_i Phi^i Gamma`` (Werner & Furuta; used for the state-feedback
  reference design).

Functions:

* :func:`zoh` -- ``(Phi, Gamma)`` by the block exponential (checked against SciPy's cont2discrete).
* :func:`zoh_noise_covariance` -- Van Loan's exact covariance of integrated white noise.
* :func:`fast_system` -> :class:`FastSystem` -- **the one fast-rate sampling** of the
  package: the Delta system with its disturbance (held, or exact continuous white noise)
  and its performance rows, which every closed loop is evaluated on (the paper's POF
  through :func:`jaxplat.control.response.steady_state_covariance`, every compensator of
  the realistic loop through :func:`jaxplat.control.loop.sample_fast`).
* :func:`sample` -> :class:`SampledSystem` -- the Delta system lifted over tau:
  everything the POF design needs (jit/vmap friendly).

The sampling rule (controllability index, pathological sampling, the choice of
``(tau, N)``) is :mod:`jaxplat.control.sampling_rule`; its names are also importable
from here.

The JAX functions are pure and work under ``jit``, ``grad`` and ``vmap``; they follow
the dtype of their inputs (enable float64 for the platform's numbers:
the model spans 1e-4 .. 1e12, float32 loses the small ZOH terms).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ..errors import ConfigError
from ..kernels.linalg import expm_small
from ..plant.statespace import Plant

__all__ = [
    "zoh",
    "zoh_noise_covariance",
    "FastSystem",
    "fast_system",
    "intensity_matrix",
    "squarings_for",
    "balanced_monodromy",
    "SampledSystem",
    "sample",
    "lifted_matrices",
    "lifted_noise_covariance",
]

# ----------------------------------------------------------------------------- ZOH


@jax.jit
def zoh(A, B, dt):
    """Zero-order-hold discretisation of ``x' = A x + B u`` over ``dt``.

    Computed as one matrix exponential of the block
    ``[[A, B], [0, 0]] * dt = expm -> [[Phi, Gamma], [0, I]]`` (Van Loan), so
    ``Phi = e^{A dt}`` and ``Gamma = int_0^dt e^{A s} ds B``.  The same function gives
    the held-disturbance matrix ``Gamma_w = zoh(A, E, dt)[1]``.

    Args:
        A: (n, n) state matrix, 1/s.
        B: (n, m) input matrix (state units per second per input unit).
        dt: hold interval, s (Python float or scalar array; may be traced).

    Returns:
        ``(Phi, Gamma)``: (n, n) and (n, m).

    Differentiable in ``A``, ``B`` and ``dt`` (through ``jax.scipy.linalg.expm``'s
    Pade/squaring steps).  Keep ``||A dt||`` moderate.
    """
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    n, m = B.shape
    dtype = jnp.result_type(A, B, dt)
    blk = jnp.zeros((n + m, n + m), dtype=dtype)
    blk = blk.at[:n, :n].set(A).at[:n, n:].set(B)
    ex = jsl.expm(blk * dt)
    return ex[:n, :n], ex[:n, n:]


@jax.jit
def zoh_noise_covariance(A, E, W, dt):
    """Exact discrete covariance of continuous white noise over one interval (Van Loan).

    For ``x' = A x + E w`` with white noise ``E[w(t) w(s)^T] = W delta(t - s)``
    (two-sided intensity ``W``; a two-sided PSD ``S_w`` in N^2/Hz gives ``W = S_w``,
    a one-sided PSD ``G_w`` gives ``W = G_w / 2``), the state increment over ``dt``
    has covariance

        Qd = int_0^dt e^{A s} E W E^T e^{A^T s} ds.

    Van Loan (1978): ``expm([[-A, E W E^T], [0, A^T]] dt) = [[., F12], [0, F22]]``,
    ``Phi = F22^T``, ``Qd = Phi F12``.  (If instead ``w`` is held constant over each
    interval, the discrete input matrix is just ``zoh(A, E, dt)[1]``.)

    Args:
        A: (n, n) state matrix, 1/s.
        E: (n, q) disturbance input matrix.
        W: (q, q) symmetric noise intensity (units of w^2 * s).
        dt: interval, s.

    Returns:
        Qd, (n, n) symmetric positive semi-definite.
    """
    A = jnp.asarray(A)
    E = jnp.asarray(E)
    n = A.shape[0]
    dtype = jnp.result_type(A, E, W, dt)
    qc = E @ jnp.asarray(W) @ E.T
    blk = jnp.zeros((2 * n, 2 * n), dtype=dtype)
    blk = blk.at[:n, :n].set(-A).at[:n, n:].set(qc).at[n:, n:].set(A.T)
    ex = jsl.expm(blk * dt)
    phi = ex[n:, n:].T
    qd = phi @ ex[:n, n:]
    return 0.5 * (qd + qd.T)


# ----------------------------------------------------------------------------- the fast rate


def intensity_matrix(W, q: int, dtype):
    """A white-noise intensity as a (q, q) matrix: scalar (the same for every input),
    (q,) diagonal or (q, q)."""
    w = jnp.asarray(W, dtype=dtype)
    if w.ndim == 0:
        return w * jnp.eye(q, dtype=dtype)
    if w.ndim == 1:
        return jnp.diag(w)
    return w


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FastSystem:
    """The shaped evaluation plant sampled at ``Delta``.

    State ``[x (plant), x_d (disturbance filter)]``.

    Attributes:
        Phi: (n, n) ``e^{A Delta}``;  Gamma: (n, m) ZOH input matrix.
        Qd: (n, n) covariance of the disturbance increment over one step.
        C: (p, n) sensor rows (AA-filtered if the plant has the filter).
        Cz: (r, n) performance rows incl. ``Dzw`` acting on the filter's output.
        Dzu: (r, m) feed-through of ``u`` into ``z``.
        delta: () fast step, s.
        Gamma_w: (n, q) ZOH input matrix of the (held) input that drives ``E``: the
            white noise into the shaping filter when shaped, else the forces.
        Dzw: (r, q) feed-through of that input into ``z`` (zero when shaped).
    """

    Phi: jax.Array
    Gamma: jax.Array
    Qd: jax.Array
    C: jax.Array
    Cz: jax.Array
    Dzu: jax.Array
    delta: jax.Array
    Gamma_w: jax.Array
    Dzw: jax.Array
    scale: jax.Array | None = None


def balanced_monodromy(fs: FastSystem, mono):
    """``S^-1 M S`` with ``S = diag(fs.scale, 1 ...)``: the monodromy matrix in the balanced
    coordinates of the sampling (modal rates scaled by omega), same eigenvalues.

    In physical coordinates the entries of ``M`` span ~16 orders of magnitude with every
    mode retained, and a nonsymmetric eigensolver's cost and accuracy suffer; balanced,
    they are O(omega Delta).  ``fs.scale = None``: ``mono`` unchanged.
    """
    if fs.scale is None:
        return mono
    s = jnp.concatenate([fs.scale, jnp.ones(mono.shape[0] - fs.scale.shape[0], dtype=mono.dtype)])
    return mono * s[None, :] / s[:, None]


def squarings_for(A, scale, dt, target: float = 0.25) -> int:
    """Number of squarings so that ``||S^-1 A S dt / 2^k|| <= target`` in the 1- and inf-norms (concrete)."""
    s = np.asarray(scale, dtype=float)
    a = np.asarray(A, dtype=float) * s[None, :] / s[:, None]
    # both the 1- and the inf-norm: the Van Loan block holds A^T as well as A
    nrm = max(float(np.max(np.sum(np.abs(a), axis=0))), float(np.max(np.sum(np.abs(a), axis=1)))) * float(dt)
    return max(0, int(math.ceil(math.log2(max(nrm, 1e-300) / target))))


@functools.partial(jax.jit, static_argnames=("k", "noise"))
def _sample_core(A, B, E, W, scale, dt, k, noise):
    # Balanced coordinates x = S xt (S = diag(scale)): the modal blocks become
    # [[0, w], [-w, -2 zeta w]], whose norm is w instead of w^2 (1e13 -> 4e6 1/s).
    n = A.shape[0]
    s = scale
    At = A * s[None, :] / s[:, None]
    Bt = B / s[:, None]
    Et = E / s[:, None]
    h = dt / 2.0**k
    m = B.shape[1]
    # expm_small needs ||At h||_1 <= 0.25 (squarings_for); a static k that is too small
    # for this plant (a traced design stiffer than the one k was chosen for) gives NaN,
    # never a silently inaccurate exponential (sample_fast raises on concrete input)
    ok = jnp.maximum(jnp.max(jnp.sum(jnp.abs(At), axis=0)), jnp.max(jnp.sum(jnp.abs(At), axis=1))) * h <= 0.5
    blk = jnp.zeros((n + m, n + m), dtype=A.dtype).at[:n, :n].set(At).at[:n, n:].set(Bt)
    ex = expm_small(blk * h)
    phi, gam = ex[:n, :n], ex[:n, n:]
    if noise == "continuous":
        # Van Loan at the small step h: expm([[-A, EWE^T], [0, A^T]] h) = [[., F12], [0, F22]],
        # Q(h) = F22^T F12.  It cannot be taken at dt directly: -A's stiff modes overflow.
        qc = Et @ W @ Et.T
        vl = jnp.zeros((2 * n, 2 * n), dtype=A.dtype).at[:n, :n].set(-At).at[:n, n:].set(qc)
        vl = vl.at[n:, n:].set(At.T)
        ev = expm_small(vl * h)
        qd = ev[n:, n:].T @ ev[:n, n:]
    else:
        qd = jnp.zeros((n, n), dtype=A.dtype)

    def body(c, _):
        p_, g_, q_ = c
        # e^{2hA} = (e^{hA})^2; Gamma(2h) = Phi(h) Gamma(h) + Gamma(h);
        # Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T (the two halves are independent)
        q_n = q_ + p_ @ q_ @ p_.T if noise == "continuous" else q_  # static branch
        return (p_ @ p_, p_ @ g_ + g_, q_n), None

    (phi, gam, qd), _ = jax.lax.scan(body, (phi, gam, qd), None, length=k)
    _, gw = _held_gamma(At, Et, dt, k)
    if noise == "held":
        # white noise of intensity W held over each step: covariance W / dt per step
        qd = gw @ (W / dt) @ gw.T
    qd = 0.5 * (qd + qd.T)
    nan = jnp.asarray(jnp.nan, dtype=A.dtype)
    phi, gam, qd, gw = (jnp.where(ok, x, nan) for x in (phi, gam, qd, gw))
    phi = phi * s[:, None] / s[None, :]
    gam = gam * s[:, None]
    gw = gw * s[:, None]
    qd = qd * s[:, None] * s[None, :]
    return phi, gam, qd, gw


def _held_gamma(At, Et, dt, k):
    n, q = Et.shape
    blk = jnp.zeros((n + q, n + q), dtype=At.dtype).at[:n, :n].set(At).at[:n, n:].set(Et)
    ex = expm_small(blk * dt / 2.0**k)
    phi, g = ex[:n, :n], ex[:n, n:]

    def body(c, _):
        p_, g_ = c
        return (p_ @ p_, p_ @ g_ + g_), None

    (phi, g), _ = jax.lax.scan(body, (phi, g), None, length=k)
    return phi, g


@functools.partial(jax.jit, static_argnames=("noise",))
def _sample_pade(A, B, E, W, dt, noise):
    # the plant's own scale: jax.scipy.linalg.expm picks its squarings at run time
    # (traced designs), fine while ||A dt|| is moderate (the reduced plants of the paper path)
    phi, gam = zoh(A, B, dt)
    _, gw = zoh(A, E, dt)
    if noise == "held":
        qd = gw @ (W / dt) @ gw.T
        qd = 0.5 * (qd + qd.T)
    elif noise == "continuous":
        qd = zoh_noise_covariance(A, E, W, dt)
    else:
        qd = jnp.zeros_like(phi)
    return phi, gam, qd, gw


def fast_rate_args(N, noise: str) -> int:
    """``int(N)`` after checking ``N >= 1`` and the noise model (ValueError otherwise)."""
    if noise not in ("continuous", "held", "none"):
        raise ConfigError(f"noise must be 'continuous', 'held' or 'none', got {noise!r}")
    N = int(N)
    if N < 1:
        raise ConfigError(f"N must be a positive integer, got {N}")
    return N


def fast_system(plant: Plant, tau, N: int, W, *, Cz=None, Dzu=None, Dzw=None, scale=None,
                noise: str = "held", k: int | None = None) -> FastSystem:
    """The one fast-rate sampling: ``plant`` at ``Delta = tau / N`` with exact ZOH and exact noise.

    ``x_{j+1} = Phi x_j + Gamma u_j + n_j`` with ``u`` held over each step and ``n_j`` the
    disturbance's contribution over the step (covariance ``Qd``).

    Args:
        plant: continuous :class:`~jaxplat.plant.statespace.Plant` (``A, B, C, E``).
        tau: output period, s; N: sub-steps per period (static).
        W: two-sided intensity of the white noise into ``E``, N^2 s: scalar, (q,) or (q, q).
        Cz: (r, n) performance rows (default: none, r = 0); Dzu: (r, m) feed-through of
            ``u`` (default 0); Dzw: (r, q) of the disturbance input (default 0).
        scale: (n,) balancing of the states (``x = S xt``; modal rates scaled by omega),
            used with ``k``; default ones.
        noise: ``"held"`` (one sample per step, held: covariance ``W / Delta``, the paper's
            model), ``"continuous"`` (exact covariance of continuous white noise) or
            ``"none"`` (``Qd = 0``: the dynamics only, e.g. for stability margins).
        k: the exponential.  None: :func:`zoh` (``jax.scipy.linalg.expm``, its own scaling
            at run time: moderately stiff plants, traced designs).  An int: the degree-12
            Taylor polynomial in balanced coordinates and ``k`` static squarings
            (:func:`squarings_for`), accurate where ``||A Delta|| ~ 1e8`` (every mode of
            the FE model); a ``k`` too small for a traced plant gives NaN, never a
            silently inaccurate result.

    Returns:
        :class:`FastSystem`.
    """
    N = fast_rate_args(N, noise)
    dtype = plant.A.dtype
    n, m, q = plant.A.shape[0], plant.B.shape[1], plant.E.shape[1]
    W = intensity_matrix(W, q, dtype)
    dt = jnp.asarray(tau, dtype=dtype) / N
    if k is None:
        phi, gam, qd, gw = _sample_pade(plant.A, plant.B, plant.E, W, dt, noise)
    else:
        s = jnp.ones(n, dtype=dtype) if scale is None else scale
        phi, gam, qd, gw = _sample_core(plant.A, plant.B, plant.E, W, s, dt, int(k), noise)
    Cz = jnp.zeros((0, n), dtype=dtype) if Cz is None else jnp.asarray(Cz, dtype=dtype)
    r = Cz.shape[0]
    Dzu = jnp.zeros((r, m), dtype=dtype) if Dzu is None else jnp.asarray(Dzu, dtype=dtype)
    Dzw = jnp.zeros((r, q), dtype=dtype) if Dzw is None else jnp.asarray(Dzw, dtype=dtype)
    return FastSystem(Phi=phi, Gamma=gam, Qd=qd, C=plant.C, Cz=Cz, Dzu=Dzu, delta=dt, Gamma_w=gw, Dzw=Dzw,
                      scale=scale)


# ----------------------------------------------------------------------------- lifting


@functools.partial(jax.jit, static_argnums=2)
def lifted_matrices(Phi, Gamma, N: int):
    """Powers and lifted input matrices of the Delta system over one ``tau = N Delta``.

    Args:
        Phi: (n, n) Delta-system state matrix.
        Gamma: (n, m) Delta-system input matrix.
        N: number of sub-intervals (static Python int >= 1).

    Returns:
        ``(Phi_N, Gamma_held, Gamma_lift)``: ``Phi^N`` (n, n); ``sum_{i<N} Phi^i Gamma``
        (n, m), the input matrix with ``u`` held over all of ``tau``; and
        ``[Phi^{N-1} Gamma, ..., Phi Gamma, Gamma]`` (n, N m) (paper Eq. 53), whose
        block ``l`` multiplies the input applied on sub-interval ``l``.
    """
    n, m = Gamma.shape

    def body(p, _):
        return Phi @ p, p

    phi_n, powers = jax.lax.scan(body, jnp.eye(n, dtype=Phi.dtype), None, length=N)
    # powers[i] = Phi^i, i = 0..N-1; block l of Gamma_lift is Phi^{N-1-l} Gamma.
    blocks = jnp.einsum("iab,bm->iam", powers[::-1], Gamma)  # (N, n, m)
    gamma_lift = jnp.transpose(blocks, (1, 0, 2)).reshape(n, N * m)
    gamma_held = jnp.sum(blocks, axis=0)
    return phi_n, gamma_held, gamma_lift


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SampledSystem:
    """The Delta and tau systems of a plant (paper Eq. 51-53).

    Attributes:
        Phi: (n, n) ``e^{A Delta}``.
        Gamma: (n, m) ZOH actuator input matrix over ``Delta``.
        Gamma_w: (n, q) ZOH disturbance input matrix over ``Delta`` (``w`` held).
        Phi_tau: (n, n) ``Phi^N = e^{A tau}``.
        Gamma_tau: (n, m) ``sum_{i<N} Phi^i Gamma``: the tau system's input matrix when
            ``u`` is held over the whole of ``tau`` (state-feedback reference design).
        Gamma_lift: (n, N m) ``[Phi^{N-1} Gamma, ..., Gamma]`` (paper's ``Gamma_tau``,
            Eq. 53): ``x((k+1) tau) = Phi_tau x(k tau) + Gamma_lift U``.
        Gamma_w_lift: (n, N q) the same for the disturbance held per sub-interval.
        tau: output-sampling period, s (scalar array).
        delta: sub-interval ``tau / N``, s (scalar array).
        N: number of sub-intervals (static metadata).
    """

    Phi: jax.Array
    Gamma: jax.Array
    Gamma_w: jax.Array
    Phi_tau: jax.Array
    Gamma_tau: jax.Array
    Gamma_lift: jax.Array
    Gamma_w_lift: jax.Array
    tau: jax.Array
    delta: jax.Array
    N: int = dataclasses.field(metadata=dict(static=True))

    @property
    def n_states(self) -> int:
        return self.Phi.shape[-1]

    @property
    def n_inputs(self) -> int:
        return self.Gamma.shape[-1]


def sample(plant: Plant, tau, N: int) -> SampledSystem:
    """Sample a plant for periodic output feedback (paper Eq. 51-53).

    Args:
        plant: continuous :class:`~jaxplat.plant.statespace.Plant` (A, B, E used).
        tau: output-sampling period, s (float or scalar array; may be traced).
        N: number of sub-intervals per ``tau`` (static Python int >= 1).

    Returns:
        :class:`SampledSystem` with ``Delta = tau / N``.

    No checks are made here (they need concrete values); call :func:`check_sampling`
    on concrete inputs.
    """
    N = int(N)
    if N < 1:
        raise ConfigError(f"N must be a positive integer, got N={N}")
    return _sample(plant, tau, N)


@functools.partial(jax.jit, static_argnums=2)
def _sample(plant, tau, N):
    A = jnp.asarray(plant.A)
    dtype = jnp.result_type(A, plant.B, plant.E)
    tau = jnp.asarray(tau, dtype=dtype)
    delta = tau / N
    fs = fast_system(plant, tau, N, 0.0, noise="none")  # the one fast-rate sampling
    phi, gamma, gamma_w = fs.Phi, fs.Gamma, fs.Gamma_w
    phi_tau, gamma_tau, gamma_lift = lifted_matrices(phi, gamma, N)
    _, _, gamma_w_lift = lifted_matrices(phi, gamma_w, N)
    return SampledSystem(Phi=phi, Gamma=gamma, Gamma_w=gamma_w, Phi_tau=phi_tau, Gamma_tau=gamma_tau,
                         Gamma_lift=gamma_lift, Gamma_w_lift=gamma_w_lift, tau=tau, delta=delta, N=N)


def lifted_noise_covariance(sys: SampledSystem, W):
    """Covariance of the state after one period from white noise held per fast step.

    ``Gamma_w_lift (I_N (x) W / Delta) Gamma_w_lift^T`` (n, n): the ``N`` held samples of
    one period are independent with covariance ``W / Delta`` each; the POF design's
    initial-state weight ``X0`` (:func:`jaxplat.control.pof.design_pof`).

    Args:
        sys: :class:`SampledSystem`.  W: (q, q) two-sided intensity, N^2 s.
    """
    W = jnp.asarray(W)
    return sys.Gamma_w_lift @ jnp.kron(jnp.eye(sys.N, dtype=W.dtype), W / sys.delta) @ sys.Gamma_w_lift.T
