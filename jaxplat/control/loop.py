"""The realistic sampled loop: evaluation plant, fast-rate sampling, periodic compensators.

docs/realistic_loop.md has the physics and the measured table.  Conventions:

* **Evaluation plant** (:func:`evaluation_plant`): the modal plant of
  :mod:`jaxplat.plant.statespace` with every mode below ``f_max_hz`` (default: every mode of
  the FE model), the damping model of ``design.damping`` (use ``model="modal"``,
  0.5 %, for evaluation), an optional analog anti-aliasing (AA) low-pass per sensor
  whose states are part of ``A`` (``C`` reads the *filtered* sensor voltage), and the
  static correction of the modes left out (a feed-through ``Dz`` of actuator voltage
  and disturbance force into the displacement-type outputs).  The performance output
  ``z = Cz x + Dzu u + Dzw w`` stacks the *unfiltered* sensor voltages (p, V), the RWA
  translation (3, m) and the force transmitted to the base (3, N).
* **Fast-rate sampling** (:func:`sample_fast`): ``x_{j+1} = Phi x_j + Gamma u_j + n_j``
  at ``Delta = tau / N`` with ``u`` held over each step (exact ZOH), and the exact
  covariance ``Qd`` of the continuous band-limited disturbance over one step.  The
  exponential is taken in balanced modal coordinates by scaling and squaring, so it
  stays accurate where ``||A Delta|| ~ 1e8`` (the 688 kHz modes); a non-finite result
  raises :class:`SamplingError`.
* **Compensator** (:class:`Compensator`): one N-periodic form at the fast rate,
  ``u_j = Cc[l] xc_j + Dc[l] y_j``, ``xc_{j+1} = Ac[l] xc_j + Bc[l] y_j``, ``l = j mod N``,
  ``y_j = y(j Delta)``.  A computation delay of d fast steps is a shift register in
  front of the output (:func:`jaxplat.control.compensator.delay_compensator`), which makes ``Dc = 0``.
* **Closed loop** (:func:`closed_loop_periodic`, :func:`loop_response`): the monodromy
  matrix over one ``tau``, its spectral radius, the stationary periodic covariance
  and the RMS / 3 sigma statistics over the fast instants, and the gain margin test
  (spectral radius with the compensator's output scaled by 2).

The evaluation plant itself (incl. the sensor type, current or charge amplifier) is
:mod:`jaxplat.plant.evalplant`, the compensators :mod:`jaxplat.control.compensator`, the
sampled system :mod:`jaxplat.control.sampling`: import their names from there.

Everything numerical is pure JAX (``jit``/``grad``/``vmap``); the mode count and the
number of squarings are static and are chosen from concrete values by the builders.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, DesignError, SamplingError
from ..kernels.linalg import dlyap
from ..plant.disturbance import band_limit_filter, shaped_output, shaped_plant
from ..plant.evalplant import EvalPlant, evaluation_plant, realistic_design
from ..plant.statespace import reduced_plant
from .compensator import Compensator
from .sampling import FastSystem, balanced_monodromy, fast_rate_args, fast_system, squarings_for

__all__ = [
    "sample_fast",
    "closed_loop_periodic",
    "LoopResult",
    "periodic_covariance",
    "output_rows",
    "loop_response",
    "realistic_evaluation_plant",
    "REALISTIC",
    "loop_frf",
    "loop_harmonic",
]


def sample_fast(ev: EvalPlant, tau, N: int, W, *, f_band: float = 1000.0, shaped: bool = True,
                noise: str = "continuous", k: int | None = None) -> FastSystem:
    """Sample the evaluation plant at ``Delta = tau / N`` (exact ZOH, exact noise).

    Args:
        ev: :class:`EvalPlant`.
        tau: output period, s; N: sub-steps per period (static).
        W: (q, q) two-sided intensity of the white noise, N^2 s.
        f_band: band edge of the disturbance's shaping filter
            (:func:`jaxplat.plant.disturbance.band_limit_filter`), Hz.
        shaped: drive the plant through the shaping filter (the paper run's band-limited
            disturbance); False: the plant's ``E`` is driven directly.
        noise: ``"continuous"`` (exact covariance of continuous white noise),
            ``"held"`` (one sample per step, held; the model of :mod:`jaxplat.control.response`) or
            ``"none"`` (``Qd = 0``: only the dynamics, e.g. for stability margins).
        k: number of squarings (static); default from the concrete norm.

    Raises:
        SamplingError: if the result is not finite (concrete inputs only).
    """
    N = fast_rate_args(N, noise)
    pl = ev.plant
    dtype = pl.A.dtype
    Cz, Dzw, scale = ev.Cz, ev.Dzw, ev.scale
    if shaped:
        filt = band_limit_filter(f_band, q=pl.E.shape[1])
        pl, Cz = shaped_plant(pl, filt), shaped_output(Cz, filt, ev.Dzw)
        Dzw = jnp.zeros_like(ev.Dzw)  # the disturbance enters through the filter's states
        scale = jnp.concatenate([scale, jnp.ones(filt.Af.shape[0], dtype=dtype)])
    dt = jnp.asarray(tau, dtype=dtype) / N
    if k is None:
        if isinstance(pl.A, jax.core.Tracer) or isinstance(dt, jax.core.Tracer):
            k = 40
        else:
            k = squarings_for(pl.A, scale, dt)
    fs = fast_system(pl, tau, N, W, Cz=Cz, Dzu=ev.Dzu, Dzw=Dzw, scale=scale, noise=noise, k=int(k))
    if not isinstance(fs.Phi, jax.core.Tracer):
        bad = [nm for nm, x in (("Phi", fs.Phi), ("Gamma", fs.Gamma), ("Qd", fs.Qd))
               if not np.all(np.isfinite(np.asarray(x)))]
        if bad:
            raise SamplingError(f"sample_fast: non-finite {bad} at Delta={float(dt):.6g} s with k={k} squarings")
    return fs


@jax.jit
def closed_loop_periodic(fs: FastSystem, comp: Compensator):
    """Per-step closed-loop matrices and the monodromy matrix over one tau.

    With ``xi = [x; xc]``, ``xi_{j+1} = A_l xi_j + [n_j; 0]``,

        A_l = [[Phi + Gamma Dc_l C, Gamma Cc_l], [Bc_l C, Ac_l]],

    and the monodromy ``M = A_{N-1} ... A_1 A_0``.

    Returns:
        ``(A_l (N, n+nc, n+nc), M (n+nc, n+nc))``.
    """
    C = fs.C

    def one(ac, bc, cc, dc):
        top = jnp.concatenate([fs.Phi + fs.Gamma @ dc @ C, fs.Gamma @ cc], axis=1)
        bot = jnp.concatenate([bc @ C, ac], axis=1)
        return jnp.concatenate([top, bot], axis=0)

    a_l = jax.vmap(one)(comp.Ac, comp.Bc, comp.Cc, comp.Dc)

    def step(mm, a):
        return a @ mm, None

    mono, _ = jax.lax.scan(step, jnp.eye(a_l.shape[1], dtype=a_l.dtype), a_l)
    return a_l, mono


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LoopResult:
    """Stationary statistics of a periodic loop (over the fast instants of one tau).

    Attributes:
        z_rms: (r,) RMS of the performance outputs (:class:`EvalPlant` ``Cz`` rows).
        z_peak: (r,) ``3 max_l sigma``.
        u_rms: (m,) actuator voltage RMS, V;  u_peak: (m,) ``3 max_l sigma_u``, V.
        y_rms: (p,) RMS of the sensor signal the compensator reads, V.
        spectral_radius: () of the monodromy matrix.
        stable: ``spectral_radius < 1``; when False the statistics are ``+inf``.
    """

    z_rms: jax.Array
    z_peak: jax.Array
    u_rms: jax.Array
    u_peak: jax.Array
    y_rms: jax.Array
    spectral_radius: jax.Array
    stable: jax.Array


def _sqrt_pos(v):
    pos = v > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, v, 1.0)), 0.0)


def periodic_covariance(fs: FastSystem, comp: Compensator):
    """Stationary state covariances of the periodic loop at the N fast instants of a period.

    ``Xi_0 = dlyap(M, Q_tau)`` with ``Q_tau`` the noise accumulated over one tau
    (``S_0 = 0``, ``S_{l+1} = A_l S_l A_l^T + blkdiag(Qd, 0)``), then
    ``Xi_{l+1} = A_l Xi_l A_l^T + blkdiag(Qd, 0)``.

    Returns:
        ``(xs, rho, stable)``: (N, nt, nt) covariances (zeros where not stable), the
        monodromy matrix's spectral radius, and whether the loop is Schur stable with a
        converged Lyapunov solve.
    """
    a_l, mono = closed_loop_periodic(fs, comp)
    n = fs.Phi.shape[0]
    nt = a_l.shape[1]
    dtype = a_l.dtype
    qbar = jnp.zeros((nt, nt), dtype=dtype).at[:n, :n].set(fs.Qd)

    def prop(s, a):
        return a @ s @ a.T + qbar, s

    q_tau, _ = jax.lax.scan(prop, jnp.zeros((nt, nt), dtype=dtype), a_l)
    # stop_gradient: rho only selects the stable branch; eigvals' derivative is undefined
    # at the modulus ties of conjugate pairs, so it must not enter the gradient.
    rho = jnp.max(jnp.abs(jnp.linalg.eigvals(jax.lax.stop_gradient(balanced_monodromy(fs, mono)))))
    stable = rho < 1.0
    m_safe = jnp.where(stable, mono, jnp.zeros_like(mono))
    x0 = dlyap(m_safe, 0.5 * (q_tau + q_tau.T))  # doubling, O(n^3): fine for the ~250-state loops
    # a loop so close to the stability boundary that the solve cannot converge is not stable
    stable = stable & jnp.all(jnp.isfinite(x0))
    x0 = jnp.where(stable, x0, jnp.zeros_like(x0))
    _, xs = jax.lax.scan(prop, x0, a_l)  # xs[l] = Xi_l, l = 0..N-1
    return xs, rho, stable


def output_rows(fs: FastSystem, comp: Compensator):
    """The sensor, actuator and performance outputs of the periodic loop as rows on ``xi = [x; xc]``.

    Returns:
        ``(gy (p, nt), gu (N, m, nt), gz (N, r, nt))``: ``y = gy xi``, and at fast step
        ``l`` ``u_l = gu[l] xi_l = [Dc_l C, Cc_l] xi_l``,
        ``z_l = gz[l] xi_l = [Cz + Dzu Dc_l C, Dzu Cc_l] xi_l``.
    """
    n = fs.Phi.shape[0]
    nt = n + comp.n_states
    dtype = fs.Phi.dtype
    zc = jnp.concatenate([fs.Cz, jnp.zeros((fs.Cz.shape[0], nt - n), dtype=dtype)], axis=1)

    def rows(cc, dc):
        u = jnp.concatenate([dc @ fs.C, cc], axis=1)
        return u, zc + fs.Dzu @ u

    gu, gz = jax.vmap(rows)(comp.Cc, comp.Dc)
    gy = jnp.concatenate([fs.C, jnp.zeros((fs.C.shape[0], nt - n), dtype=dtype)], axis=1)
    return gy, gu, gz


@jax.jit
def loop_response(fs: FastSystem, comp: Compensator) -> LoopResult:
    """Stationary covariance response of the periodic loop (fast-instant statistics).

    ``Xi_0 = dlyap(M, Q_tau)`` with ``Q_tau`` the noise accumulated over one tau
    (``S_0 = 0``, ``S_{l+1} = A_l S_l A_l^T + blkdiag(Qd, 0)``), then
    ``Xi_{l+1} = A_l Xi_l A_l^T + blkdiag(Qd, 0)``; at step ``l``
    ``u_l = [Dc_l C, Cc_l] xi_l``, ``z_l = [Cz + Dzu Dc_l C, Dzu Cc_l] xi_l``.
    RMS is the mean of the N sub-instant variances, peaks ``3 max_l sigma``.
    """
    xs, rho, stable = periodic_covariance(fs, comp)
    dtype = xs.dtype
    gy, gu, gz = output_rows(fs, comp)
    var_u = jnp.einsum("lri,lij,lrj->lr", gu, xs, gu)
    var_z = jnp.einsum("lri,lij,lrj->lr", gz, xs, gz)
    var_y = jnp.einsum("ri,lij,rj->lr", gy, xs, gy)
    inf = jnp.asarray(jnp.inf, dtype=dtype)

    def g(v):
        return jnp.where(stable, v, inf)

    return LoopResult(z_rms=g(_sqrt_pos(jnp.mean(var_z, 0))), z_peak=g(3 * _sqrt_pos(jnp.max(var_z, 0))),
                      u_rms=g(_sqrt_pos(jnp.mean(var_u, 0))), u_peak=g(3 * _sqrt_pos(jnp.max(var_u, 0))),
                      y_rms=g(_sqrt_pos(jnp.mean(var_y, 0))), spectral_radius=rho, stable=stable)


def loop_frf(fs: FastSystem, comp: Compensator, freqs_hz):
    """Frequency response from the held disturbance input to ``z`` of a time-invariant loop.

    Only for compensators whose matrices are the same for every l (everything here
    but POF, which is periodic).  ``H(e^{i w Delta}) = Gz (zI - A)^-1 [Gamma_w; 0] + Dzw``
    with ``A`` the one-step closed loop and ``Gz = [Cz + Dzu Dc C, Dzu Cc]``.

    Args:
        fs: :class:`FastSystem` (use ``shaped=False`` for force-to-output FRFs).
        comp: time-invariant :class:`Compensator`.
        freqs_hz: (F,) frequencies, Hz (below ``1 / (2 Delta)``).

    Returns:
        (F, r, q) complex.
    """
    if not isinstance(comp.Ac, jax.core.Tracer):
        for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc):
            if np.asarray(x).shape[0] > 1 and not np.allclose(np.asarray(x), np.asarray(x)[:1]):
                raise ConfigError("loop_frf needs a time-invariant compensator (same matrices for every l)")
    a_l, _ = closed_loop_periodic(fs, comp)
    a = a_l[0]
    n, nt = fs.Phi.shape[0], a.shape[0]
    bw = jnp.concatenate([fs.Gamma_w, jnp.zeros((nt - n, fs.Gamma_w.shape[1]), dtype=a.dtype)], axis=0)
    gz = jnp.concatenate([fs.Cz + fs.Dzu @ comp.Dc[0] @ fs.C, fs.Dzu @ comp.Cc[0]], axis=1)
    zs = jnp.exp(2j * jnp.pi * jnp.asarray(freqs_hz) * fs.delta)

    def one(z):
        return gz @ jnp.linalg.solve(z * jnp.eye(nt, dtype=a.dtype) - a, bw) + fs.Dzw

    return jax.vmap(one)(zs)


def _modal_resolvent(A, r: int):
    """``y -> (i w I - A)^-1 y`` for an evaluation plant's ``A`` (its structure, below), per frequency.

    ``A = [[A_m, 0], [X, A_a]]`` with the modal block ``A_m = [[0, I], [-Omega^2, -D]]``
    (``Omega^2``, ``D`` diagonal, ``r`` modes; :func:`jaxplat.plant.statespace.modal_plant`) and
    the AA filter ``A_a`` driven by the modes (``X``).  Per mode the 2 x 2 block inverts in
    closed form, ``[[i w, -1], [w_i^2, i w + d_i]]^-1 = [[i w + d_i, 1], [-w_i^2, i w]] / det``
    with ``det = w_i^2 - w^2 + i w d_i``; then ``(i w I - A_a) c = y_a + X [a; b]`` (a small
    dense solve).  O(n q) per frequency instead of a dense O(n^3) solve, and exact for the
    stiff modes (no ``A`` entry of size ``omega^2`` enters a factorisation).
    """
    om2, d = -jnp.diagonal(A[r:2 * r, :r]), -jnp.diagonal(A[r:2 * r, r:2 * r])
    x, aa = A[2 * r:, :2 * r], A[2 * r:, 2 * r:]
    na = aa.shape[0]

    def apply(om, y):
        det = om2 - om**2 + 1j * om * d
        a_, b_ = ((1j * om + d) * y[:r] + y[r:2 * r]) / det, (-om2 * y[:r] + 1j * om * y[r:2 * r]) / det
        top = jnp.concatenate([a_, b_])
        if na == 0:
            return top
        c = jnp.linalg.solve(1j * om * jnp.eye(na, dtype=top.dtype) - aa, y[2 * r:] + x @ top)
        return jnp.concatenate([top, c])

    return apply


def _osborne(m, sweeps: int = 24):
    """Diagonal ``d`` (powers of 2) balancing the rows and columns of ``d^-1 m d`` (Osborne's
    iteration, every index at once; the diagonal left out).  Exact as a similarity."""
    a = jnp.abs(m) * (1.0 - jnp.eye(m.shape[0], dtype=m.dtype))

    def sweep(_, d):
        b = a * d[None, :] / d[:, None]
        r, c = jnp.sqrt(jnp.sum(b**2, axis=1)), jnp.sqrt(jnp.sum(b**2, axis=0))
        ok = (r > 0) & (c > 0)
        f = jnp.where(ok, jnp.sqrt(jnp.where(ok, r, 1.0) / jnp.where(ok, c, 1.0)), 1.0)
        return d * 2.0 ** jnp.round(jnp.log2(f))

    return jax.lax.fori_loop(0, sweeps, sweep, jnp.ones(m.shape[0], dtype=m.dtype))


def loop_harmonic(ev: EvalPlant, fs: FastSystem, comp: Compensator, freqs_hz, w_hat):
    """Steady state of the periodic loop under sinusoidal disturbances, exact at the fast instants.

    The disturbance ``w(t) = Re(w_hat e^{i w t})`` drives the evaluation plant's ``E``
    continuously (not held).  Over fast step ``j`` it adds ``G(w) w_hat e^{i w j Delta}`` with
    ``G(w) = int_0^Delta e^{A (Delta - s)} e^{i w s} ds E = (i w I - A)^-1 (e^{i w Delta} I - Phi) E``
    (``A`` commutes with ``e^{A s}``).  With ``b = [G w_hat; 0]`` on ``xi = [x; xc]`` the loop is
    ``xi_{j+1} = A_l xi_j + b e^{i w j Delta}`` (:func:`closed_loop_periodic`), whose steady state
    is ``xi_{k N + l} = e^{i w k tau} x_l``: over one period ``(e^{i w tau} I - M) x_0 = s_N``
    (``s_0 = 0``, ``s_{l+1} = A_l s_l + b e^{i w l Delta}``, ``M`` the monodromy), solved by the
    complex Schur form of ``M`` in the sampling's balanced coordinates, themselves balanced by a
    diagonal similarity (one factorisation for every frequency, two steps of iterative refinement
    per frequency), then ``x_{l+1} = A_l x_l + b e^{i w l Delta}``.  The outputs are
    ``z_l = Gz_l x_l + Dzw w_hat e^{i w l Delta}`` and ``u_l = Gu_l x_l`` (:func:`output_rows`).
    Valid for a Schur-stable loop (``M`` has no eigenvalue on the unit circle).

    Args:
        ev: the :class:`~jaxplat.plant.evalplant.EvalPlant` (``E`` (n, q) the disturbance inputs).
        fs: ``ev`` sampled at ``Delta`` without the shaping filter
            (``sample_fast(ev, tau, N, W, shaped=False, noise="none")``).
        comp: the compensator as it runs (any delay inside, :func:`delay_compensator`).
        freqs_hz: (F,) frequencies, Hz.  w_hat: (F, q) complex amplitudes of the inputs.

    Returns:
        ``(z, u)``: (F, N, r) and (F, N, m) complex; at ``t = k tau + l Delta`` the output is
        ``Re(z[:, l] e^{i w k tau})`` (the convention of :func:`jaxplat.rwa.harmonic_response`,
        so :func:`jaxplat.rwa.mean_square` and :func:`jaxplat.rwa.zeroth_harmonic` apply).
    """
    n, r = ev.plant.E.shape[0], int(ev.n_modes)
    if fs.Phi.shape[0] != n:
        raise ConfigError(f"loop_harmonic: fs has {fs.Phi.shape[0]} states, the evaluation plant {n}: sample it "
                          "without the shaping filter (shaped=False)")
    if not isinstance(ev.plant.A, jax.core.Tracer):
        a = np.asarray(ev.plant.A)
        want = np.block([[np.zeros((r, r)), np.eye(r)], [np.diag(np.diagonal(a[r:2 * r, :r])),
                                                           np.diag(np.diagonal(a[r:2 * r, r:2 * r]))]])
        if not np.array_equal(a[:2 * r, :2 * r], want) or np.any(a[:2 * r, 2 * r:] != 0):
            raise DesignError("loop_harmonic needs an evaluation plant (modal block [[0, I], [-Omega^2, -D]] and the "
                              "AA filter below it; jaxplat.plant.evalplant)")
    return _loop_harmonic(ev, fs, comp, jnp.asarray(freqs_hz, dtype=ev.plant.A.dtype), jnp.asarray(w_hat))


@jax.jit
def _loop_harmonic(ev, fs, comp, freqs_hz, w_hat):
    pl = ev.plant
    n = pl.E.shape[0]
    res = _modal_resolvent(pl.A, int(ev.n_modes))
    a_l, mono = closed_loop_periodic(fs, comp)
    N, nt = a_l.shape[0], a_l.shape[1]
    cdt = jnp.result_type(a_l.dtype, jnp.complex64)
    sc = jnp.ones(n, dtype=a_l.dtype) if fs.scale is None else fs.scale
    # coordinates: the sampling's balanced ones (S), then a diagonal balancing D of the monodromy
    # (Osborne).  With every mode and the AA filter the entries of S^-1 M S still reach ~1e12 and
    # the Schur form's backward error eps ||M|| swamps the solution; D brings ||M|| to O(10).
    # stop_gradient: any D is an exact similarity, a conditioning choice, not a function to differentiate
    s0 = jnp.concatenate([sc, jnp.ones(nt - n, dtype=a_l.dtype)])
    s = s0 * jax.lax.stop_gradient(_osborne(balanced_monodromy(fs, mono)))
    a_b = (a_l * s[None, None, :] / s[None, :, None]).astype(cdt)  # (SD)^-1 A_l (SD)
    m_b = (mono * s[None, :] / s[:, None]).astype(cdt)
    t_m, q_m = jax.scipy.linalg.schur(m_b, output="complex")
    _, gu, gz = output_rows(fs, comp)
    gu_b, gz_b = (gu * s[None, None, :]).astype(cdt), (gz * s[None, None, :]).astype(cdt)
    e, phi_e, dzw = pl.E.astype(cdt), (fs.Phi @ pl.E).astype(cdt), fs.Dzw.astype(cdt)
    delta, tau = fs.delta, fs.delta * N
    eye = jnp.eye(nt, dtype=cdt)

    # one frequency at a time (lax.map, unbatched): a batched LAPACK call can deadlock on
    # jaxlib 0.10's CPU pool (docs/montecarlo.md); inside, only matrix-vector products and
    # one triangular solve per frequency
    def one(args):
        om, w = args
        g = res(om, jnp.exp(1j * om * delta) * (e @ w) - phi_e @ w)
        b = jnp.concatenate([g, jnp.zeros(nt - n, dtype=cdt)]) / s
        rot = jnp.exp(1j * om * delta * jnp.arange(N))

        def acc(x, al):
            a, r_ = al
            return a @ x + b * r_, x

        s_n, _ = jax.lax.scan(acc, jnp.zeros(nt, dtype=cdt), (a_b, rot))
        zt = jnp.exp(1j * om * tau)

        def solve(r_):
            return q_m @ jax.scipy.linalg.solve_triangular(zt * eye - t_m, q_m.conj().T @ r_, lower=False)

        # two steps of iterative refinement: the Schur form is backward stable relative to ||M||,
        # and near a lightly damped loop pole (|e^{i w tau} - lambda| small) one solve loses
        # digits that two corrections recover (the residual in the same coordinates)
        x0 = solve(s_n)
        for _ in range(2):
            x0 = x0 + solve(s_n - (zt * x0 - m_b @ x0))
        _, xs = jax.lax.scan(acc, x0, (a_b, rot))  # xs[l] = x_l
        z = jnp.einsum("lri,li->lr", gz_b, xs) + (dzw @ w)[None, :] * rot[:, None]
        return z, jnp.einsum("lmi,li->lm", gu_b, xs)

    om = 2.0 * jnp.pi * jnp.asarray(freqs_hz, dtype=a_l.dtype)
    return jax.lax.map(one, (om, jnp.asarray(w_hat).astype(cdt)))


#: The realistic evaluation of the acceptance tests (docs/realistic_loop.md): every mode,
#: 0.5 % modal damping, a one-Delta computation delay, a 2nd-order 2 kHz AA filter per sensor.
REALISTIC = dict(modal_zeta=0.005, delay_steps=1, aa_order=2, aa_cut_hz=2000.0)


def realistic_evaluation_plant(design, *, modal_zeta: float = REALISTIC["modal_zeta"],
                               aa_order: int = REALISTIC["aa_order"],
                               aa_cut_hz: float = REALISTIC["aa_cut_hz"]) -> EvalPlant:
    """:func:`evaluation_plant` of ``design`` with every mode and modal damping ``modal_zeta``
    (the design's own damping model is replaced), and the AA filter (concrete design)."""
    d = realistic_design(design, modal_zeta)
    return evaluation_plant(d, aa_order=aa_order, aa_cut_hz=aa_cut_hz, full=reduced_plant(d, f_max_hz=np.inf))
