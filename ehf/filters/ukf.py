"""A generic unscented Kalman filter (UKF) that fits the ehf harness.

The UKF needs only ``f(x, *f_args)`` and ``h(x, *h_args)`` on 1-D states: no Jacobians, no
Hessians. It propagates a deterministic set of sigma points through the model instead of
linearising it (Julier & Uhlmann 1997; Wan & van der Merwe 2000).

Step form
---------
The same one-step predictor form as :mod:`ehf.filters`: at step k the filter holds the
predicted ``x_k, P_k``; :meth:`UKF.step` updates them with ``y_k`` (the filtered
``x_post, P_post``) and predicts ``x_k+1 = E[f(x)]`` through sigma points of
``(x_post, P_post)``, with ``P_k+1 = sum_i Wc_i (f(X_i) - x_k+1)(...)^T + q_scale Q + Q_extra``.
On a linear Gaussian model this is exactly the Kalman filter (``tests/test_ukf.py``).

Sigma points (Van der Merwe's scaled unscented transform)
---------------------------------------------------------
For an n-state ``(x, P)`` with lower Cholesky factor ``P = L L^T``::

    lambda = alpha^2 (n + kappa) - n,        c = sqrt(n + lambda) = alpha sqrt(n + kappa)
    X_0 = x,   X_j = x + c L[:, j],   X_n+j = x - c L[:, j]          (j = 1..n)
    Wm_0 = lambda / (n + lambda)
    Wc_0 = lambda / (n + lambda) + (1 - alpha^2 + beta)
    Wm_i = Wc_i = 1 / (2 (n + lambda))                                (i = 1..2n)

``alpha > 0`` sets the spread (small: points close to x; the default 1e-3 is Wan & van der
Merwe's), ``beta`` folds in prior knowledge of the distribution (2 is optimal for a
Gaussian), ``kappa`` is the secondary scaling (0 by default; ``n + kappa > 0``). References:
S. J. Julier and J. K. Uhlmann, "A new extension of the Kalman filter to nonlinear
systems", Proc. SPIE 3068 (1997); E. A. Wan and R. van der Merwe, "The unscented Kalman
filter for nonlinear estimation", Proc. IEEE AS-SPCC (2000); R. van der Merwe, "Sigma-point
Kalman filters for probabilistic inference in dynamic state-space models", PhD thesis,
OGI (2004).

Numerics: weighted sums are taken about the central point (``mean = f(X_0) + sum_i Wm_i
(f(X_i) - f(X_0))``, which is the same in exact arithmetic because the weights sum to 1),
so that the large weights of a small alpha multiply small differences, not whole values;
``P`` is symmetrised after every update and prediction; sigma points come from a Cholesky
factor, and a matrix that has none stops the run with a :class:`~ehf.core.recursion.FilterError`
naming the step. What centring cannot remove: with a small alpha the weights
``1 / (2 alpha^2 (n + kappa))`` still multiply the rounding of ``f(X_i)`` and ``h(X_i)``
themselves (~1e-16 of their size), so the default ``alpha = 1e-3`` reproduces the Kalman
filter of a linear model to about 1e-10, and ``alpha >= 0.1`` to about 1e-14.

Measurements
------------
* **Missing rows** (NaN) are skipped: the update uses the available rows only, as the EKF does.
* **Residuals.** ``residual(a, b)`` takes two (m,) arrays and returns their difference
  (m,); the default is ``a - b``. It is used for the innovation ``y - h`` and for the
  spread of the predicted measurements, so an angle measurement can wrap. For CBERS-2 the
  DSS and IRES angles are small (well inside +-90 deg), so the plain difference is right;
  :func:`angle_residual` wraps to (-180, 180] deg for measurements that can cross +-180.
* **Innovation gate.** A row whose innovation exceeds ``gate`` predicted standard
  deviations ``sqrt(S_ii)``, with S the innovation covariance of the available rows, is
  rejected for that step and flagged in ``rejected`` (``inf`` turns the gate off).

Engines
-------
The same functions run in Python (``engine="numpy"``, the reference, any model, about 0.3
ms per CBERS-2 step) or compiled with numba (``engine="numba"``, :func:`compiled_loop`,
about 0.02 ms per step): the compiled loop runs the CBERS-2 model only (its generated f and
h, the plain residual); other models and custom residuals use the numpy engine. Both
engines factor by the same loops (:func:`cholesky`), so they agree to the last bit
(``tests/test_ukf.py``).

Results fit :class:`~ehf.core.recursion.RunResult`: ``x`` is ``x_post``, ``P_diag`` the diagonal of
``P_post``; the Eq. 15 columns are those of a Kalman filter (``eq15_min_eig = gamma_max =
NaN``, ``gamma_used = 0``, ``feasible = True``).
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass

import numpy as np

from ehf.core import loop as record_loop, recursion
from ehf.core.recursion import GATE, FilterError, Parameters, RunResult, State

__all__ = ["UKF", "SigmaWeights", "angle_residual", "plain_residual", "run", "step",
           "FilterError", "RunResult"]

#: Defaults of the scaled unscented transform (Wan & van der Merwe 2000).
ALPHA, BETA, KAPPA = 1e-3, 2.0, 0.0


def plain_residual(a, b):
    """``a - b``: the default residual."""
    return np.subtract(a, b)


def angle_residual(a, b):
    """``a - b`` for angles in degrees, wrapped to (-180, 180].

    >>> float(angle_residual(179.0, -179.0))
    -2.0
    """
    d = np.subtract(a, b, dtype=float)
    return 180.0 - np.mod(180.0 - d, 360.0)


@dataclass(frozen=True)
class SigmaWeights:
    """Van der Merwe's scaled sigma-point weights for ``n`` states (module docstring).

    Attributes
    ----------
    n : int
    alpha, beta, kappa : float
    lam : float
        ``lambda = alpha^2 (n + kappa) - n``.
    c : float
        ``sqrt(n + lambda)``, the scale of the Cholesky columns.
    Wm, Wc : ndarray, (2n + 1,)
        Weights of the mean and of the covariance.
    """

    n: int
    alpha: float = ALPHA
    beta: float = BETA
    kappa: float = KAPPA

    def __post_init__(self):
        n = int(self.n)
        if n < 1:
            raise ValueError(f"the UKF needs at least one state, got n = {n}")
        alpha = recursion.finite_scalar(self.alpha, "alpha")
        beta = recursion.finite_scalar(self.beta, "beta")
        kappa = recursion.finite_scalar(self.kappa, "kappa")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0 (the spread of the sigma points), got {alpha}")
        if not n + kappa > 0:
            raise ValueError(f"kappa must satisfy n + kappa > 0 (n = {n}), got {kappa}")
        lam = alpha**2 * (n + kappa) - n
        spread = n + lam                                   # = alpha^2 (n + kappa) > 0
        Wm = np.full(2 * n + 1, 0.5 / spread)
        Wc = Wm.copy()
        Wm[0] = lam / spread
        Wc[0] = lam / spread + (1.0 - alpha**2 + beta)
        for name, value in (("n", n), ("alpha", alpha), ("beta", beta), ("kappa", kappa),
                            ("lam", lam), ("c", float(np.sqrt(spread)))):
            object.__setattr__(self, name, value)
        for name, value in (("Wm", Wm), ("Wc", Wc)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    def offsets(self, L):
        """Offsets ``X_i - x`` of the 2n + 1 sigma points (rows) for the factor ``L``."""
        return sigma_offsets(L, self.c)


#: The status codes: the one table of :mod:`ehf.core.recursion`; a NOT_PD failure names its
#: matrix by a ``detail`` of :data:`ehf.core.recursion.MATRICES`.
OK, NOT_PD, NON_FINITE = recursion.OK, recursion.NOT_PD, recursion.NON_FINITE
P_MATRIX, INNOVATION_MATRIX, POSTERIOR_MATRIX = (recursion.P_MATRIX, recursion.INNOVATION_MATRIX,
                                                 recursion.POSTERIOR_MATRIX)

# The functions from here to :func:`step` are written so that numba compiles them as they
# are (explicit row selection, no np.ix_, no closures): the numpy engine runs them in
# Python, the compiled engine (:func:`compiled_loop`) compiles the very same functions.


#: The factor and its inverse by loops in both engines: at ``alpha = 1e-3`` the weights
#: ``~1e5`` multiply the rounding of ``h(X_i)``, so one ulp of difference in a factor
#: (LAPACK's against the compiled loops) grows to ~1e-9 deg over a record, while the same
#: loops let the two engines agree to the last bit.
cholesky = recursion.cholesky_by_loops
tril_inverse = recursion.tril_inverse_by_loops


def factor(P):
    """``(L, ok)``: the lower Cholesky factor of the symmetrised ``P`` (:func:`cholesky`)."""
    return cholesky(0.5 * (P + P.T))


def sigma_offsets(L, c):
    """Offsets ``X_i - x`` (rows) of the 2n + 1 sigma points: 0, ``+c L[:, j]``, ``-c L[:, j]``."""
    n = L.shape[0]
    out = np.zeros((2 * n + 1, n))
    for j in range(n):
        for a in range(n):
            v = c * L[a, j]
            out[1 + j, a] = v
            out[1 + n + j, a] = -v
    return out


def _block(A, rows):
    """``A[rows][:, rows]`` by loops."""
    out = np.empty((rows.size, rows.size))
    for i in range(rows.size):
        for j in range(rows.size):
            out[i, j] = A[rows[i], rows[j]]
    return out


def _columns(A, rows):
    """``A[:, rows]`` by loops (contiguous)."""
    out = np.empty((A.shape[0], rows.size))
    for i in range(A.shape[0]):
        for j in range(rows.size):
            out[i, j] = A[i, rows[j]]
    return out


def _spread(dV, Wm):
    """Mean offset ``mu = sum_i Wm_i (v_i - v_0)`` and the deviations ``e_i = v_i - mean``
    from the deviations ``dV`` (2n + 1, d) about point 0 (row 0 zero)."""
    mu = np.ascontiguousarray(Wm[1:]) @ np.ascontiguousarray(dV[1:])
    return mu, dV - mu


def _weighted_cov(A, B, W):
    """``sum_i W_i A_i^T B_i``: ``A^T diag(W) B`` for rows ``A_i``, ``B_i``."""
    WB = np.empty_like(B)
    for i in range(B.shape[0]):
        WB[i] = W[i] * B[i]
    return np.ascontiguousarray(A.T) @ WB


def update(x, P, y, rows, dX, dZ, dy, Wm, Wc, R, gate):
    """The measurement update from the sigma points of ``(x, P)``.

    Parameters
    ----------
    x, P : ndarray
        The predicted estimate and covariance.
    y : ndarray, (m,)
        The measurement (NaN where missing); ``rows`` the indices present.
    dX : ndarray, (2n + 1, n)
        Sigma-point offsets (:func:`sigma_offsets`).
    dZ : ndarray, (2n + 1, m)
        ``residual(h(X_i), h(X_0))`` (row 0 zero); ``dy = residual(y, h(X_0))``.
    Wm, Wc : ndarray
        The weights (:class:`SigmaWeights`).
    R : ndarray, (m, m)
    gate : float
        Innovation gate in predicted standard deviations ``sqrt(S_ii)``.

    Returns
    -------
    tuple
        ``(status, x_post, P_post, y_res, rejected)``; status :data:`OK` or
        :data:`NOT_PD` (the innovation covariance has no factor).
    """
    m = y.size
    rejected = np.zeros(m, dtype=np.bool_)
    y_res = np.full(m, np.nan)
    mu, E_all = _spread(dZ, Wm)
    innov = (dy - mu)[rows]
    E = _columns(E_all, rows)
    S = _weighted_cov(E, E, Wc) + _block(R, rows)
    S = 0.5 * (S + S.T)
    if gate < np.inf:
        keep = recursion.gated(rows, innov, np.diag(S).copy(), gate, rejected)
        rows, innov, E, S = rows[keep], innov[keep], _columns(E, keep), _block(S, keep)
    if rows.size == 0:
        return OK, x.copy(), P.copy(), y_res, rejected
    Pxz = _weighted_cov(np.ascontiguousarray(dX[1:]), np.ascontiguousarray(E[1:]), Wc[1:])
    cs, ok = cholesky(S)
    if not ok:
        return NOT_PD, x, P, y_res, rejected
    K = Pxz @ recursion.spd_inverse_from_factor(tril_inverse(cs))
    x_post = x + K @ innov
    P_post = P - K @ S @ np.ascontiguousarray(K.T)
    P_post = 0.5 * (P_post + P_post.T)
    for i in range(rows.size):
        y_res[rows[i]] = innov[i]
    return OK, x_post, P_post, y_res, rejected


def predict(FX, Wm, Wc, Qk):
    """``x_k+1 = E[f(X)]`` and ``P_k+1 = sum_i Wc_i e_i e_i^T + Qk`` from ``FX = f(X_i)``."""
    mu, E = _spread(FX - FX[0], Wm)
    x_next = FX[0] + mu
    P_next = _weighted_cov(E, E, Wc) + Qk
    return x_next, 0.5 * (P_next + P_next.T)


def finite(x_next, P_next, x_post, P_post):
    """Whether every entry of the step's results is finite."""
    return (np.all(np.isfinite(x_next)) and np.all(np.isfinite(P_next))
            and np.all(np.isfinite(x_post)) and np.all(np.isfinite(P_post)))


def _raise(status, detail, k):
    """The FilterError of a status code at step k (nothing for :data:`OK`)."""
    if status != OK:
        recursion.raise_failure(status, k, detail, np.nan, 0.0, np.nan)


def _evaluate(fn, name, points, args, shape, n, m):
    """``fn`` at every sigma point, stacked (2n + 1, *shape), shape-checked."""
    out = np.empty((points.shape[0],) + shape)
    for i, p in enumerate(points):
        v = fn(p, *args)
        if np.shape(v) != shape:
            raise ValueError(f"the model's {name} has shape {np.shape(v)}; Q and R ({n} states, "
                             f"{m} measurements) need {shape}")
        out[i] = v
    return out


def _check_parameters(parameters, weights):
    if not isinstance(parameters, Parameters):
        raise ValueError(f"parameters must be an ehf.core.recursion.Parameters, got "
                         f"{type(parameters).__name__}")
    parameters.check_kalman("UKF")
    if weights.n != parameters.n:
        raise ValueError(f"the sigma weights are for {weights.n} states but Q is "
                         f"{parameters.Q.shape}")


def step(model, parameters, weights, state, y, f_args=(), h_args=(), q_scale=1.0,
         Q_extra=0.0, residual=None):
    """One UKF step from ``state`` (predicted ``x_k, P_k``) with measurement ``y_k``.

    Parameters
    ----------
    model : object
        Provides ``f(x, *f_args)`` (n,) and ``h(x, *h_args)`` (m,).
    parameters : ehf.core.recursion.Parameters
        Q, R and the gate (``hinf=False``).
    weights : SigmaWeights
    state : ehf.core.recursion.State
    y : array_like, (m,)
        Measurement, NaN where missing.
    q_scale, Q_extra : float, float or ndarray
        The step's process weight is ``q_scale Q + Q_extra``.
    residual : callable, optional
        ``residual(a, b)`` on (m,) arrays (default ``a - b``).

    Returns
    -------
    tuple
        ``(new_state, x_post, P_post, y_res, rejected)``; ``y_res`` (m,) is the innovation
        ``y - E[h(x)]``, NaN where missing or rejected, ``rejected`` (m,) flags the rows the
        gate refused.

    Raises
    ------
    FilterError
        A matrix has no Cholesky factor or the state became non-finite; ``state`` is
        unchanged, as always.
    """
    p, s, W = parameters, state, weights
    res = plain_residual if residual is None else residual
    n, m, k = p.n, p.m, s.k
    y = recursion.measurement(y, m, k)
    rows = recursion.available_rows(y)
    rejected = np.zeros(m, dtype=np.bool_)
    y_res = np.full(m, np.nan)
    x, P = s.x, s.P
    with np.errstate(over="ignore", invalid="ignore"):
        x_post, P_post = x, P
        if rows.size:
            L, ok = factor(P)
            if not ok:
                _raise(NOT_PD, P_MATRIX, k)
            dX = sigma_offsets(L, W.c)
            Z = _evaluate(model.h, "h", x + dX, h_args, (m,), n, m)
            dZ = np.zeros_like(Z)
            for i in range(1, Z.shape[0]):
                dZ[i] = res(Z[i], Z[0])
            dy = np.asarray(res(y, Z[0]), dtype=float)
            status, x_post, P_post, y_res, rejected = update(x, P, y, rows, dX, dZ, dy, W.Wm,
                                                             W.Wc, p.R, p.gate)
            _raise(status, INNOVATION_MATRIX, k)
        L, ok = factor(P_post)
        if not ok:
            _raise(NOT_PD, POSTERIOR_MATRIX, k)
        dX = sigma_offsets(L, W.c)
        FX = _evaluate(model.f, "f", x_post + dX, f_args, (n,), n, m)
        x_next, P_next = predict(FX, W.Wm, W.Wc, q_scale * p.Q + Q_extra)
    if not finite(x_next, P_next, x_post, P_post):
        _raise(NON_FINITE, 0, k)
    new = State(x=x_next, P=P_next, Pbar=s.Pbar, lam=s.lam, k=k + 1)
    return new, x_post, P_post, y_res, rejected


def run(model, parameters, state, ys, f_args=None, h_args=None, q_scale=None, substeps=None,
        gap_q=None, Q_gap=None, progress=None, *, alpha=ALPHA, beta=BETA, kappa=KAPPA,
        residual=None, engine="numpy"):
    """Run the UKF over a record; the contract of :func:`ehf.filters.run`.

    Parameters
    ----------
    model : object
        Provides ``f(x, *f_args)`` and ``h(x, *h_args)``.
    parameters : ehf.core.recursion.Parameters
        ``Parameters(Q=Q, R=R, gate=gate)`` (an EKF's; ``hinf=True`` is refused).
    state : ehf.core.recursion.State
        The initial state (``State.initial(x0, P0)``).
    ys : array_like, (N, m)
        Measurements, NaN where missing.
    f_args, h_args : sequence of tuples, optional
        Per-step extra arguments of ``f`` and ``h``.
    q_scale, substeps, gap_q, Q_gap : array_like, optional
        As :func:`ehf.filters.run` (:func:`ehf.core.recursion.step_plan`): step k propagates in
        ``substeps[k]`` sub-steps, the first with the measurement, the others without;
        sub-step i uses ``q_scale[k] Q + (2i + 1) gap_q[k] Q_gap``.
    progress : callable, optional
        ``progress(k, N)`` about every 2 % of the record and at the end.
    alpha, beta, kappa : float
        Sigma-point scaling (:class:`SigmaWeights`).
    residual : callable, optional
        ``residual(a, b)`` for the measurements (default ``a - b``; see :func:`angle_residual`).
    engine : {"numpy", "numba"}
        The same functions run in Python (any model) or compiled with numba
        (:func:`compiled_loop`: models with generated code, with the plain residual only; ``f_args = (u_k, dt_k)``, ``h_args = (s_k,)``; ``progress`` every 4096 steps).

    Returns
    -------
    result : RunResult
    final : State

    Raises
    ------
    ValueError
        Bad inputs, before anything runs.
    FilterError
        The filter diverged; ``exc.partial`` holds the steps before the failing one.
    """
    weights = SigmaWeights(parameters.n if isinstance(parameters, Parameters) else 1,
                           alpha, beta, kappa)
    _check_parameters(parameters, weights)
    state.check(parameters)
    if residual is not None and not callable(residual):
        raise ValueError(f"residual must be a callable residual(a, b), got {residual!r}")
    ys, f_args, h_args, q_scale, substeps, gap_q, Q_gap = recursion.record_inputs(
        parameters, ys, f_args, h_args, q_scale, substeps, gap_q, Q_gap)
    N = ys.shape[0]
    nothing = np.full(parameters.m, np.nan)
    out = RunResult.kalman(N, parameters.n, parameters.m)
    if engine == "numba":
        if getattr(model, "generated", None) is None or residual is not None:
            raise ValueError("the compiled UKF runs models with generated code (CBERS-2 and "
                             "declared models, ehf.models.declare) with the plain residual "
                             "only; use engine='numpy' for other models")
        return _run_compiled(model, parameters, weights, state, ys, f_args, h_args,
                             (q_scale, substeps, gap_q, Q_gap), out, progress)
    if engine != "numpy":
        raise ValueError(f"engine must be 'numpy' or 'numba', got {engine!r}")
    now = [state]
    memory = recursion.gate_memory(parameters.m)

    def first(k):
        out.x_prior[k] = now[0].x
        now[0], out.x[k], P_post, out.innovation[k], out.rejected[k] = step(
            model, parameters, weights, now[0], ys[k], f_args[k], h_args[k], q_scale[k],
            recursion.gap_weight(0, gap_q[k], Q_gap), residual)
        out.P_diag[k] = np.diag(P_post)
        out.widened[k] = recursion.recover_from_lockout(now[0].P, memory, ys[k],
                                                        out.rejected[k])

    def rest(k, i):
        now[0] = step(model, parameters, weights, now[0], nothing, f_args[k], h_args[k],
                      q_scale[k], recursion.gap_weight(i, gap_q[k], Q_gap), residual)[0]

    record_loop.drive(N, substeps, out, first, rest, progress)
    return out, now[0]


# ----------------------------------------------------------------- the compiled engine

def _f_at(p, x, u, dt):
    """The model's generated f (``_f``, bound by :func:`compiled_loop`) at ``x``, constants ``p``."""
    out = np.empty(x.size)
    _f(x, u, dt, p, out)                      # noqa: F821 -- bound by compiled_loop
    return out


def _h_at(p, x, s):
    """The model's generated h (``_h`` and its size ``M``, bound by :func:`compiled_loop`)."""
    out = np.empty(M)                         # noqa: F821
    _h(x, s, p, out)                          # noqa: F821
    return out


def _compiled_step(p, x, P, y, u, dt, s, sigma, Qk, R, gate):
    """:func:`step` on arrays with the plain residual (what the compiled loop runs): the
    same :func:`factor`, :func:`sigma_offsets`, :func:`update`, :func:`predict` in the same
    order, with the model's generated f and h (:func:`_f_at`, :func:`_h_at`).

    ``p`` holds the model's constants, ``sigma`` the weights ``(Wm, Wc, c)`` (:class:`SigmaWeights`). Returns
    ``(status, detail, x_next, P_next, x_post, P_post, y_res, rejected)``.
    """
    Wm, Wc, c = sigma
    n, m = x.size, y.size
    rows = recursion.available_rows(y)
    x_post, P_post = x.copy(), P.copy()
    y_res = np.full(m, np.nan)
    rejected = np.zeros(m, dtype=np.bool_)
    if rows.size > 0:
        L, ok = factor(P)
        if not ok:
            return NOT_PD, P_MATRIX, x, P, x, P, y_res, rejected
        dX = sigma_offsets(L, c)
        Z = np.empty((dX.shape[0], m))
        for i in range(dX.shape[0]):
            Z[i] = _h_at(p, x + dX[i], s)
        dZ = np.zeros_like(Z)
        for i in range(1, Z.shape[0]):
            dZ[i] = plain_residual(Z[i], Z[0])
        dy = plain_residual(y, Z[0])
        status, x_post, P_post, y_res, rejected = update(x, P, y, rows, dX, dZ, dy, Wm, Wc,
                                                         R, gate)
        if status != OK:
            return status, INNOVATION_MATRIX, x, P, x, P, y_res, rejected
    L, ok = factor(P_post)
    if not ok:
        return NOT_PD, POSTERIOR_MATRIX, x, P, x, P, y_res, rejected
    dX = sigma_offsets(L, c)
    FX = np.empty((dX.shape[0], n))
    for i in range(dX.shape[0]):
        FX[i] = _f_at(p, x_post + dX[i], u, dt)
    x_next, P_next = predict(FX, Wm, Wc, Qk)
    status = OK if finite(x_next, P_next, x_post, P_post) else NON_FINITE
    return status, 0, x_next, P_next, x_post, P_post, y_res, rejected


def _loop(p, inp, W, gate, sigma, x, P, memory, out, info):
    """The record loop of :func:`run`: :func:`_compiled_step` at every
    (sub-)step of the record ``inp`` (:data:`ehf.filters.fast.Inputs`) with the weights ``W``
    (:data:`ehf.filters.fast.Weights`), writing ``out`` (:data:`ehf.filters.fast.Outputs`); stops at a
    failure with ``info = (status, step, detail)``. ``x, P`` and the gate's lock-out count
    ``memory`` are advanced in place (:func:`ehf.core.recursion.recover_from_lockout`)."""
    nothing = np.full(inp.Y.shape[1], np.nan)
    for j in range(inp.Y.shape[0]):
        for i in range(inp.NSUB[j]):
            Qk = inp.QS[j] * W.Q + recursion.gap_weight(i, inp.GQ[j], W.Q_gap)
            y = inp.Y[j] if i == 0 else nothing
            if i == 0:
                out.x_prior[j] = x
            status, detail, x_n, P_n, x_post, P_post, y_res, rejected = _compiled_step(
                p, x, P, y, inp.U[j], inp.DT[j], inp.S[j], sigma, Qk, W.R, gate)
            if status != OK:
                info[0], info[1], info[2] = status, j, detail
                return
            if i == 0:
                out.x[j] = x_post
                for a in range(x.size):
                    out.P_diag[j, a] = P_post[a, a]
                out.innovation[j] = y_res
                out.rejected[j] = rejected
            x[:] = x_n
            P[:] = P_n
            if i == 0:
                out.widened[j] = recursion.recover_from_lockout(P, memory, y, rejected)
    info[0], info[1] = OK, inp.Y.shape[0]


_COMPILED = {}
_LOCK = threading.Lock()


def compiled_loop(model):
    """:func:`_loop` compiled with numba for ``model`` (the same functions; built once per
    process and model).

    The model's generated f and h are bound into the same code as
    :func:`ehf.filters.fast.compiled_loop` binds them, because functions passed as
    arguments would defeat numba's on-disk cache. Only the plain residual compiles; a
    custom ``residual`` runs on the numpy engine. The compiled code is cached beside
    :mod:`ehf.filters.fast`'s, in a directory keyed by the sources it is compiled from
    (this module, the generated model and :mod:`ehf.core.recursion`).
    """
    key = model.generated.DIGEST
    with _LOCK:                            # the ladder's threads may ask at once
        if key not in _COMPILED:
            _COMPILED[key] = _compile(model)
    return _COMPILED[key]


_JITABLE = (plain_residual, cholesky, tril_inverse, factor, sigma_offsets, _block, _columns,
            _spread, _weighted_cov, update, predict, finite)


def _compile(model):
    """Register the functions as jitable and make the cached dispatcher of :func:`_loop`
    bound to ``model``."""
    from ehf.core import kernel
    from ehf.filters import fast                     # the compiled overloads of ehf.core.recursion

    g = model.generated
    for fn in (g.f, g.h):
        kernel.jitable(fn)               # as ehf.filters.fast binds them: fills its buffer
    for fn in _JITABLE:
        kernel.jitable(fn, nogil=True)
    bound = {"_f": g.f, "_h": g.h, "M": model.m}
    tag = g.DIGEST
    f_at = kernel.jitable(fast.rebind(_f_at, bound, tag), nogil=True)
    h_at = kernel.jitable(fast.rebind(_h_at, bound, tag), nogil=True)
    step_ = kernel.jitable(fast.rebind(_compiled_step, {"_f_at": f_at, "_h_at": h_at}, tag),
                           nogil=True)
    return fast.cached_njit(fast.rebind(_loop, {"_compiled_step": step_}, tag), "ukf",
                            (g, recursion, sys.modules[__name__]))


def _run_compiled(model, parameters, weights, state, ys, f_args, h_args, plan, out, progress):
    """The ``engine="numba"`` branch of :func:`run`; ``plan`` is
    :func:`ehf.core.recursion.step_plan`'s ``(q_scale, substeps, gap_q, Q_gap)``."""
    q_scale, substeps, gap_q, Q_gap = plan
    from ehf.filters import fast
    N = ys.shape[0]
    n_u, n_s = len(model.inputs), len(model.signals)
    try:
        U = np.array([np.asarray(a[0], dtype=float) for a in f_args]).reshape(N, n_u)
        DT = np.array([float(a[1]) for a in f_args]).reshape(N)
        S = np.array([np.asarray(a[0], dtype=float) for a in h_args]).reshape(N, n_s)
    except (TypeError, ValueError, IndexError) as exc:
        raise ValueError("the compiled UKF needs f_args = [(u_k, dt_k), ...] and h_args = "
                         f"[(s_k,), ...] of the model's sizes: {exc}") from None
    loop = compiled_loop(model)
    x, P = np.array(state.x, dtype=float), np.array(state.P, dtype=float)
    memory = recursion.gate_memory(parameters.m)
    info = np.zeros(3, dtype=np.int64)
    W = fast.weights(parameters, Q_gap)
    sigma = (weights.Wm, weights.Wc, weights.c)

    for sl in record_loop.chunks(N, progress, substeps):
        loop(model.p, fast.Inputs(ys[sl], U[sl], S[sl], DT[sl], q_scale[sl], substeps[sl],
                                  gap_q[sl]), W, float(parameters.gate), sigma, x, P, memory,
             fast.Outputs(*(getattr(out, f)[sl] for f in fast.Outputs._fields)), info)
        if info[0] != OK:
            k = state.k + sl.start + int(info[1])
            record_loop.raise_with_partial(lambda: _raise(int(info[0]), int(info[2]), k), out,
                                           k - state.k)
    return out, State(x=x, P=P, Pbar=state.Pbar, lam=state.lam, k=state.k + N)



class UKF(recursion.HoldsState):
    """Unscented Kalman filter for any model with ``f(x, *f_args)`` and ``h(x, *h_args)``.

    Parameters
    ----------
    model : object
        Provides ``f`` and ``h`` on 1-D states (no Jacobians needed).
    x0 : array_like, (n,)
        Initial (predicted) estimate.
    P0 : array_like, (n, n)
        Initial covariance, symmetric positive definite.
    Q : array_like, (n, n)
        Process-noise covariance, positive semidefinite.
    R : array_like, (m, m)
        Measurement-noise covariance, positive definite.
    alpha, beta, kappa : float
        Van der Merwe's sigma-point scaling (module docstring; :class:`SigmaWeights`):
        ``alpha > 0`` (default 1e-3), ``beta`` (2, optimal for Gaussians), ``kappa`` with
        ``n + kappa > 0`` (default 0).
    residual : callable, optional
        ``residual(a, b)`` on (m,) measurement arrays, default ``a - b``. For CBERS-2 the
        DSS/IRES angles are small and the plain difference is right; use
        :func:`angle_residual` for angles that may cross +-180 deg.
    gate : float
        Innovation gate in predicted standard deviations ``sqrt(S_ii)`` (default
        :data:`ehf.core.recursion.GATE`; ``numpy.inf`` turns it off).

    Attributes
    ----------
    parameters : ehf.core.recursion.Parameters
    weights : SigmaWeights
    state : ehf.core.recursion.State
    x, P, k : the predicted estimate and covariance of the next step, and its index
    x_post, P_post, y_res, rejected : results of the last :meth:`step` (None before the first)
    eq15_min_eig, gamma_max, gamma_used, feasible : always NaN, NaN, 0.0, True (a Kalman
        filter), so that the UKF reads like the others of :mod:`ehf.filters`.
    """

    def __init__(self, model, x0, P0, Q, R, alpha=ALPHA, beta=BETA, kappa=KAPPA,
                 residual=None, gate=GATE):
        parameters = Parameters(Q=Q, R=R, gate=gate)
        state = State.initial(x0, P0)
        state.check(parameters)
        weights = SigmaWeights(parameters.n, alpha, beta, kappa)
        if residual is not None and not callable(residual):
            raise ValueError(f"residual must be a callable residual(a, b), got {residual!r}")
        self.model, self.parameters, self.state, self.weights = model, parameters, state, weights
        self.residual = residual
        self.x_post = self.P_post = self.y_res = self.rejected = None
        self.eq15_min_eig = self.gamma_max = float("nan")
        self.gamma_used, self.feasible = 0.0, True

    def step(self, y, f_args=(), h_args=(), q_scale=1.0, Q_extra=0.0):
        """Update with ``y_k`` (NaN = missing), then predict ``x_k+1``, ``P_k+1``.

        The prediction adds ``q_scale Q + Q_extra``. On a :class:`FilterError` the filter
        is left as it was before the step.
        """
        (self.state, self.x_post, self.P_post, self.y_res, self.rejected) = step(
            self.model, self.parameters, self.weights, self.state, y, f_args, h_args,
            q_scale, Q_extra, self.residual)

    def run(self, ys, f_args=None, h_args=None, q_scale=None, substeps=None, gap_q=None,
            Q_gap=None, progress=None):
        """Run over a record (module-level :func:`run`); return the :class:`RunResult`.

        The filter's state moves to the end of the record (or stays where it was when the
        run raises).
        """
        W = self.weights
        result, self.state = run(self.model, self.parameters, self.state, ys, f_args, h_args,
                                 q_scale, substeps, gap_q, Q_gap, progress, alpha=W.alpha,
                                 beta=W.beta, kappa=W.kappa, residual=self.residual)
        return result
