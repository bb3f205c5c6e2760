"""The H-infinity filter's worst-case promise, measured on linear models.

The promise (Simon, *Optimal State Estimation*, 2006, ch. 11, the game-theoretic discrete
H-infinity filter; the paper's Eq. 6) is that the energy ratio ::

            sum_{k=0}^{N-1} ||x_k - xhat_k||^2_{S_bar}
    J = ----------------------------------------------------------------------------------
        ||x_0 - xhat_0||^2_{P0^-1} + sum_{k=0}^{N-1} ||w_k||^2_{Q^-1} + sum_{k=0}^{N-1} ||v_k||^2_{R^-1}

stays below ``1 / gamma`` for *every* disturbance: initial error ``x_0 - xhat_0``, process
noise ``w_k`` (``x_{k+1} = F x_k + w_k``) and measurement noise ``v_k`` (``y_k = H x_k + v_k``).

Which estimate, which indices, which condition
----------------------------------------------
This module measures J exactly (:func:`energy_ratio`) and finds its maximum over all
disturbances (:func:`adversarial_disturbances`). What it finds for the filter of
:mod:`ehf.filters` (Eqs. 10-12, ``xhat_{k+1} = F xhat_k + F K_k (y_k - H xhat_k)``,
``K_k = E_k^-1 H^T R^-1``, ``E_k = P_k^-1 - gamma S_bar + H^T R^-1 H``):

* **The estimate with the guarantee is the predicted one**, ``xhat_k = filter.x`` *before*
  step k (it uses ``y_0 .. y_{k-1}``), summed over ``k = 0 .. N-1``, the game being over
  ``x_0 - xhat_0``, ``w_0 .. w_{N-1}`` and ``v_0 .. v_{N-1}`` (``w_{N-1}`` and ``v_{N-1}`` do
  not reach any of these errors; a worst case sets them to 0, so including them or not
  changes nothing). This filter is exactly the *a priori* ("strictly causal") central
  H-infinity filter of Hassibi, Sayed & Kailath (IEEE TAC 41(1), 1996; *Indefinite-Quadratic
  Estimation and Control*, SIAM 1999): with ``Ptilde_k = (P_k^-1 - gamma S_bar)^-1``,
  ``E_k^-1 H^T R^-1 = Ptilde_k H^T (H Ptilde_k H^T + R)^-1``.
* **The condition it needs is the a-priori one**, ``P_k^-1 - gamma S_bar > 0`` at every
  ``k = 0 .. N-1``, *not* Eq. 15. Eq. 15 (``P_k^-1 - gamma S_bar + H^T R^-1 H > 0``) is
  weaker: it can hold at every step while ``J_max > 1/gamma``. The simplest reason is
  the ``k = 0`` term alone: with ``w = v = 0``, ``J >= ||e_0||^2_{S_bar} /
  ||e_0||^2_{P0^-1}``, whose supremum ``lambda_max(P0 S_bar)`` exceeds ``1/gamma`` exactly
  when ``P0^-1 - gamma S_bar`` is not positive definite, whatever the measurements add to
  Eq. 15. The same happens at later steps: ``tests/test_guarantee.py`` has a 2-state model
  where, at ``gamma = 0.23``, Eq. 15 holds at all 25 steps, the a-priori condition fails at
  steps 5-9 (and holds again from step 10), and the worst case is ``J = 58.57 = 13.5 / gamma``. Where the a-priori
  condition holds at every step, every worst case found is below ``1 / gamma`` (on that
  model at ``gamma = 0.2``: ``J_max = 4.859 < 5``; the Kalman filter's is 7.341). (The package's default Eq. 15 policy,
  ``"guard"``, runs gamma only where the a-priori condition holds with a margin.)
* **The filtered estimate has no such guarantee.** ``RunResult.x = x_post = xhat_k + K_k
  y~_k`` (it uses ``y_k``) can exceed ``1/gamma`` even where the a-priori condition, and so
  Eq. 15, holds at every step: one scalar step with ``P0 = 1, R = 10, gamma = 0.99`` gives
  ``J_max = 8.27 > 1/gamma = 1.01`` (the gain ``K = 0.91`` trusts the noisy measurement; the
  H-infinity *a posteriori* filter of Hassibi et al. uses ``P H^T (H P H^T + R)^-1 = 0.091``
  instead). The filtered sum then runs over ``k = 0 .. N-1`` with the same denominator.

For a linear model the filter's gains depend on ``P_k`` only, which does not depend on the
data; started at ``xhat_0 = 0`` the filter is a linear time-varying map of its data, so the
errors are a linear map of the disturbance vector ``d = (x_0 - xhat_0, w, v)``:
``e = T d``, ``J(d) = d^T T^T Sbar T d / d^T W d`` with ``W = blockdiag(P0^-1, Q^-1 ..., R^-1
...)``, and ``J_max`` is the largest generalised eigenvalue of ``(T^T Sbar T, W)``.
:func:`adversarial_disturbances` builds T column by column by running the package's filter
on unit disturbances, computes ``J_max`` (a singular value problem in whitened
coordinates, which also handles a semidefinite Q), re-runs the filter on the maximising
sequence to check it realises ``J_max``, and runs gradient ascent from random starts (J
evaluated by simulating and filtering) as an independent check that nothing beats it.

The innovation gate is off (``gate = inf``) and Eq. 15 failures raise
(``infeasible = "raise"``) throughout: neither the gate nor a policy is part of the theory,
and both would make the filter nonlinear in its data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ehf.filters import registry
from ehf.runs.energy import (RANGE_TOL, _pd_inverse, _psd_factor, disturbances,  # noqa: F401
                             energy_ratio, energy_terms, error_energy, quadratic_sum, ratio)
from ehf.models.examples import Linear
from ehf.filters.extended import ExtendedFilter
from ehf.core.recursion import Parameters, State

__all__ = ["energy_terms", "energy_ratio", "quadratic_sum", "simulate", "linear_system",
           "LinearRecord", "linear_filter", "run_filter", "FilterRun", "gamma_limits",
           "adversarial_disturbances", "WorstCase"]

# ----------------------------------------------------------------------------- linear models

class LinearRecord(NamedTuple):
    """A simulated linear record: true states ``x_0 .. x_{N-1}`` (N, n), measurements (N, m)
    (NaN where missing), and the disturbances ``w_0 .. w_{N-1}`` (N, n), ``v_0 .. v_{N-1}``
    (N, m; NaN where missing). ``truth[0] - x0`` is the initial error."""

    truth: np.ndarray
    ys: np.ndarray
    w: np.ndarray
    v: np.ndarray


def simulate(F, H, x0_true, w, v):
    """``x_{k+1} = F x_k + w_k``, ``y_k = H x_k + v_k`` for ``k = 0 .. N-1`` (N = len(v)).

    Returns ``(truth, ys)``: ``truth[k] = x_k`` and ``ys[k] = y_k`` (NaN where ``v_k`` is).
    """
    F, H = np.atleast_2d(F).astype(float), np.atleast_2d(H).astype(float)
    w = np.asarray(w, dtype=float).reshape(-1, F.shape[0])
    v = np.asarray(v, dtype=float).reshape(-1, H.shape[0])
    N = v.shape[0]
    if w.shape[0] < N - 1:
        raise ValueError(f"{N} steps need at least {N - 1} process disturbances")
    truth = np.empty((N, F.shape[0]))
    x = np.asarray(x0_true, dtype=float).copy()
    for k in range(N):
        truth[k] = x
        if k + 1 < N:
            x = F @ x + w[k]
    return truth, truth @ H.T + v


def linear_system(F, H, Q, R, x0, P0, N, seed=0, missing=None):
    """Simulate ``x_{k+1} = F x_k + w_k``, ``y_k = H x_k + v_k`` with Gaussian disturbances.

    ``x0`` is the filter's initial estimate; the truth starts at ``x0 + e_0`` with
    ``e_0 ~ N(0, P0)``; ``w_k ~ N(0, Q)`` (Q may be semidefinite: w stays in its range) and
    ``v_k ~ N(0, R)``. ``missing`` (N, m) of bool marks measurements to drop (NaN in ys and v).

    Returns
    -------
    LinearRecord
        ``(truth, ys, w, v)``.
    """
    rng = np.random.default_rng(seed)
    F = np.atleast_2d(F).astype(float)
    H = np.atleast_2d(H).astype(float)
    n, m = F.shape[0], H.shape[0]
    Bq, _ = _psd_factor(Q, "Q")
    Lp = np.linalg.cholesky(np.atleast_2d(P0).astype(float))
    Lr = np.linalg.cholesky(np.atleast_2d(R).astype(float))
    e0 = Lp @ rng.standard_normal(n)
    w = rng.standard_normal((N, Bq.shape[1])) @ Bq.T
    v = rng.standard_normal((N, m)) @ Lr.T
    if missing is not None:
        v = np.where(np.asarray(missing, dtype=bool), np.nan, v)
    truth, ys = simulate(F, H, np.asarray(x0, dtype=float) + e0, w, v)
    return LinearRecord(truth=truth, ys=ys, w=w, v=v)


def linear_filter(F, H, Q, R, P0, gamma, S_bar=None, x0=None, filter=None):
    """The package's filter on ``ehf.models.examples.Linear(F, H)``, innovation gate off, Eq. 15
    failures raise.

    ``filter`` names a filter of the extended family (:mod:`ehf.filters.registry`); by default the
    EHF at ``gamma``, or the EKF (the Kalman filter) at ``gamma = 0``."""
    F = np.atleast_2d(F).astype(float)
    H = np.atleast_2d(H).astype(float)
    x0 = np.zeros(F.shape[0]) if x0 is None else x0
    spec = registry.get(filter or ("ekf" if gamma == 0 else "ehf"))
    if spec.family != "extended":
        raise ValueError(f"the worst case is computed for the extended family's filters, "
                         f"not {spec.name!r} ({spec.family})")
    parameters = Parameters(Q=Q, R=R, **spec.rung, gamma=gamma, S_bar=S_bar,
                            infeasible="raise", gate=np.inf)
    return ExtendedFilter(Linear(F, H), parameters, State.initial(x0, P0))


class FilterRun(NamedTuple):
    """Errors and conditions of one run, one row per step ``k = 0 .. N-1``.

    ``predicted[k] = x_k - filter.x`` before step k (the estimate from ``y_0 .. y_{k-1}``);
    ``filtered[k] = x_k - filter.x_post`` after it (``= RunResult.x``, uses ``y_k``);
    ``eq15_min_eig[k]``: smallest eigenvalue of ``P_k^-1 - gamma S_bar + H^T R^-1 H`` (NaN
    for the EKF); ``prior_min_eig[k]``: of ``P_k^-1 - gamma S_bar``; ``feasible[k]``: Eq. 15.
    """

    predicted: np.ndarray
    filtered: np.ndarray
    feasible: np.ndarray
    eq15_min_eig: np.ndarray
    prior_min_eig: np.ndarray


def run_filter(filt, truth, ys):
    """Step ``filt`` (an :class:`ehf.filters.EKF` or subclass) through ``ys`` one step at a
    time and return the :class:`FilterRun` against ``truth``."""
    truth = np.asarray(truth, dtype=float)
    ys = np.asarray(ys, dtype=float)
    N, n = truth.shape
    p = filt.parameters
    gamma, S = p.gamma, np.asarray(p.S_bar)
    pred, post = np.empty((N, n)), np.empty((N, n))
    feas = np.empty(N, dtype=bool)
    eq15, prior = np.empty(N), np.empty(N)
    for k in range(N):
        pred[k] = truth[k] - filt.x
        prior[k] = np.linalg.eigvalsh(np.linalg.inv(filt.P) - gamma * S).min()
        filt.step(ys[k])
        post[k] = truth[k] - filt.x_post
        feas[k] = bool(filt.feasible)
        eq15[k] = np.nan if filt.eq15_min_eig is None else filt.eq15_min_eig
    return FilterRun(pred, post, feas, eq15, prior)


def _system(F, H, Q, R, S_bar, missing, N):
    """A linear system's matrices as 2-D float arrays, S_bar (default identity) and the
    (N, m) mask of missing measurements (default none), checked."""
    F, H, Q, R = (np.atleast_2d(a).astype(float) for a in (F, H, Q, R))
    n, m = F.shape[0], H.shape[0]
    S = np.eye(n) if S_bar is None else np.atleast_2d(S_bar).astype(float)
    miss = np.zeros((N, m), dtype=bool) if missing is None else np.asarray(missing, bool)
    if miss.shape != (N, m):
        raise ValueError(f"missing must have shape ({N}, {m}), got {miss.shape}")
    return F, H, Q, R, S, miss


def gamma_limits(F, H, Q, R, P0, N, S_bar=None, missing=None, iterations=60):
    """``(gamma_prior, gamma_eq15)``: the largest gamma for which the a-priori condition
    ``P_k^-1 - gamma S_bar > 0``, respectively Eq. 15, holds at every step ``k = 0 .. N-1``.

    Bisection on the Riccati recursion of Eq. 12 (which does not depend on the data; P_k
    grows with gamma, so each condition holds on an interval ``[0, limit)``). ``missing``
    (N, m) of bool drops measurement rows as the filter does. ``inf`` if S_bar weights
    nothing at step 0.
    """
    F, H, Q, R, S, miss = _system(F, H, Q, R, S_bar, missing, N)
    n, m = F.shape[0], H.shape[0]
    infos = []
    for k in range(N):
        a = ~miss[k]
        Ha = H[a]
        infos.append(Ha.T @ np.linalg.solve(R[np.ix_(a, a)], Ha) if a.any() else np.zeros((n, n)))

    def holds(g):
        P = np.atleast_2d(P0).astype(float)
        prior_ok = eq15_ok = True
        for k in range(N):
            # Just below a limit E is nearly singular and P can overflow: the condition is
            # lost there, which the bisection reads as "fails".
            try:
                Pinv = np.linalg.inv(P)
                prior_ok &= np.linalg.eigvalsh(Pinv - g * S).min() > 0
                E = Pinv + infos[k] - g * S
                if not np.linalg.eigvalsh(E).min() > 0:
                    return False, False           # E >= P^-1 - g S: the prior fails too
                P = F @ np.linalg.solve(E, F.T) + Q
            except np.linalg.LinAlgError:
                return False, False
            if not np.all(np.isfinite(P)):
                return False, False
            P = 0.5 * (P + P.T)
        return prior_ok, eq15_ok

    A0 = np.linalg.inv(np.atleast_2d(P0).astype(float)) + infos[0]
    Lw = np.linalg.cholesky(np.linalg.inv(A0))
    top = np.linalg.eigvalsh(Lw.T @ S @ Lw).max()
    if top <= 0:
        return np.inf, np.inf
    limits = []
    for which in (0, 1):
        lo, hi = 0.0, 1.0 / top            # Eq. 15 at step 0 bounds both
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if holds(mid)[which]:
                lo = mid
            else:
                hi = mid
        limits.append(lo)
    return tuple(limits)


# ----------------------------------------------------------------------------- the worst case

@dataclass
class WorstCase:
    """The disturbance that maximises J for one linear filter, and the checks around it.

    Attributes
    ----------
    J_max : float
        Largest J over all disturbances: the largest generalised eigenvalue of
        ``(T^T Sbar T, W)``.
    bound : float
        ``1 / gamma`` (``inf`` for the Kalman filter).
    x0_error, w, v : ndarray
        A maximising disturbance (n,), (N, n), (N, m) (NaN where missing), scaled to unit
        energy (denominator 1).
    J_realised : float
        :func:`energy_ratio` of a fresh run of the filter on that disturbance (equals
        ``J_max`` up to rounding).
    ascent : ndarray, (starts,)
        Best J reached by gradient ascent from each random start.
    ascent_max : float
        Largest J at *any* point the ascent evaluated (each one simulated and filtered).
    feasible : bool
        Eq. 15 held at every step ``k = 0 .. N-1``.
    prior_ok : bool
        The a-priori condition ``P_k^-1 - gamma S_bar > 0`` held at every step.
    eq15_min_eig, prior_min_eig : ndarray, (N,)
        The smallest eigenvalues per step.
    T : ndarray, (N n, n + N n + N m)
        Error map ``e = T d`` for ``d = (x0_error, w_0 .. w_{N-1}, v_0 .. v_{N-1})``.
    estimate : str
        ``"predicted"`` or ``"filtered"``.
    """

    J_max: float
    bound: float
    x0_error: np.ndarray
    w: np.ndarray
    v: np.ndarray
    J_realised: float
    ascent: np.ndarray
    ascent_max: float
    feasible: bool
    prior_ok: bool
    eq15_min_eig: np.ndarray
    prior_min_eig: np.ndarray
    T: np.ndarray
    estimate: str

    @property
    def ratio(self):
        """``J_max * gamma``: below 1 where the guarantee holds."""
        return self.J_max / self.bound


def adversarial_disturbances(F, H, Q, R, P0, gamma, N, *, S_bar=None, estimate=None,
                             missing=None, starts=3, iterations=10, seed=0, filter=None):
    """The disturbance sequence that maximises J for the linear filter at ``gamma``.

    The filter is :func:`linear_filter` (the EHF at ``gamma``, the Kalman filter at 0), run
    from ``xhat_0 = 0`` on the model ``x_{k+1} = F x_k + w_k``, ``y_k = H x_k + v_k``,
    ``k = 0 .. N-1``. Its errors are ``e = T d`` with ``d = (x_0 - xhat_0, w_0 .. w_{N-1},
    v_0 .. v_{N-1})``; T is built column by column by running the filter on unit
    disturbances. In whitened coordinates ``d = D z`` (``D = blockdiag(P0^1/2, B_Q, R^1/2)``,
    ``B_Q B_Q^T = Q`` on the range of Q, so Q may be semidefinite; the missing rows of v
    are left out), ``J = ||Sbar^1/2 T D z||^2 / ||z||^2`` and ``J_max`` is the square of the
    largest singular value, equal to the largest generalised eigenvalue of
    ``(T^T Sbar T, W)`` when Q > 0.

    Gradient ascent then starts from ``starts`` random z (``iterations`` steps each, with a
    backtracking step size), evaluating every J by simulating the model and running a
    fresh filter (:func:`energy_ratio`), as an independent check that no sequence beats
    ``J_max``.

    Parameters
    ----------
    estimate : {"predicted", "filtered"}, optional
        The estimate scored: ``filter.x`` before each step or ``x_post`` after it
        (``RunResult.x``); default the one the filter's promise is about
        (:attr:`ehf.filters.registry.Filter.guaranteed`: the predicted one of the paper's filters).
    filter : str, optional
        The filter (:func:`linear_filter`; default the EHF, the Kalman filter at gamma 0).
    missing : array_like of bool, (N, m), optional
        Measurements absent at each step.

    Returns
    -------
    WorstCase

    Raises
    ------
    ehf.filters.FilterError
        When Eq. 15 fails at some step (``infeasible="raise"``).
    """
    if estimate is None:
        estimate = registry.get(filter or ("ekf" if gamma == 0 else "ehf")).guaranteed
    if estimate not in ("predicted", "filtered"):
        raise ValueError(f"estimate must be 'predicted' or 'filtered', got {estimate!r}")
    F, H, Q, R, S, miss = _system(F, H, Q, R, S_bar, missing, N)
    P0 = np.atleast_2d(P0).astype(float)
    n, m = F.shape[0], H.shape[0]
    nd = n + N * n + N * m

    def split(d):
        e0 = d[:n]
        w = d[n:n + N * n].reshape(N, n)
        v = d[n + N * n:].reshape(N, m).copy()
        v[miss] = np.nan
        return e0, w, v

    def run(d):
        e0, w, v = split(d)
        truth, ys = simulate(F, H, e0, w, v)
        return (run_filter(linear_filter(F, H, Q, R, P0, gamma, S_bar, filter=filter), truth, ys),
                (e0, w, v))

    def errors(r):
        return r.predicted if estimate == "predicted" else r.filtered

    # T, one column per unit disturbance (missing measurements: a zero column).
    T = np.zeros((N * n, nd))
    first = None
    v_missing = np.concatenate([np.zeros(n + N * n, dtype=bool), miss.ravel()])
    for j in range(nd):
        if v_missing[j]:
            continue
        d = np.zeros(nd)
        d[j] = 1.0
        r, _ = run(d)
        first = r if first is None else first
        T[:, j] = errors(r).ravel()
    if first is None:
        first, _ = run(np.zeros(nd))

    # Whitening: d = D z, ||z||^2 = d^T W d.
    Bq, _ = _psd_factor(Q, "Q")
    blocks = [np.linalg.cholesky(P0)] + [Bq] * N
    for k in range(N):
        a = ~miss[k]
        Dk = np.zeros((m, int(a.sum())))
        if a.any():
            Dk[a] = np.linalg.cholesky(R[np.ix_(a, a)])
        blocks.append(Dk)
    D = np.zeros((nd, sum(b.shape[1] for b in blocks)))
    r0 = c0 = 0
    for b in blocks:
        D[r0:r0 + b.shape[0], c0:c0 + b.shape[1]] = b
        r0, c0 = r0 + b.shape[0], c0 + b.shape[1]
    Bs, _ = _psd_factor(S, "S_bar")
    M = np.kron(np.eye(N), Bs.T) @ T @ D                     # J(z) = ||M z||^2 / ||z||^2
    _, sv, Vt = np.linalg.svd(M, full_matrices=False)
    J_max = float(sv[0] ** 2) if sv.size else 0.0
    z_star = Vt[0]
    e0, w, v = split(D @ z_star)
    r, _ = run(D @ z_star)
    J_realised = energy_ratio(errors(r), S, e0, P0, w, Q, v, R)

    # Gradient ascent from random starts, every J simulated and filtered.
    rng = np.random.default_rng(seed)
    G = M.T @ M
    best = np.empty(starts)
    seen = 0.0

    def J_of(z):
        d = D @ z
        rz, (e0z, wz, vz) = run(d)
        return energy_ratio(errors(rz), S, e0z, P0, wz, Q, vz, R)

    for s in range(starts):
        z = rng.standard_normal(D.shape[1])
        J = J_of(z)
        seen = max(seen, J)
        step = 1.0
        for _ in range(iterations):
            zz = z @ z
            g = 2.0 * (G @ z - J * z) / zz                      # gradient of the quotient
            gn = np.linalg.norm(g)
            if gn == 0:
                break
            for _ in range(8):                                  # backtracking
                z_try = z + step * np.sqrt(zz) * g / gn
                J_try = J_of(z_try)
                seen = max(seen, J_try)
                if J_try > J:
                    z, J = z_try, J_try
                    step = min(2.0 * step, 4.0)
                    break
                step *= 0.5
            else:
                break
        best[s] = J

    bound = np.inf if gamma == 0 else 1.0 / gamma
    return WorstCase(J_max=J_max, bound=bound, x0_error=e0, w=w, v=v, J_realised=J_realised,
                     ascent=best, ascent_max=float(seen), feasible=bool(first.feasible.all()),
                     prior_ok=bool((first.prior_min_eig > 0).all()),
                     eq15_min_eig=first.eq15_min_eig, prior_min_eig=first.prior_min_eig,
                     T=T, estimate=estimate)
