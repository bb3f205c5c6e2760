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
The reference (``engine="numpy"``, :func:`step`, any model, about 0.3 ms per CBERS-2 step)
runs these functions in Python. The compiled engine (``engine="numba"``,
:func:`compiled_loop`, :func:`run_compiled`; about 3.5 us per CBERS-2 step) runs models with
generated code (CBERS-2 and declared models) with the plain residual; custom residuals use
the numpy engine. Its step (:func:`_compiled_step`) is :func:`step` on buffers made once per
record, with the same operations in the same order: the same factor loops
(:func:`cholesky`), and every product formed by the same BLAS call as numpy's ``@``, so the
two engines agree to the last bit (``tests/test_ukf.py``; the comment above
:func:`_compiled_step` says why nothing less would do at ``alpha = 1e-3``).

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
                             (q_scale, substeps, gap_q, Q_gap), progress)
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
#
# The compiled step (_compiled_step) is step() written for the machine: the same operations
# in the same order, on buffers made once per record (workspace), nothing allocated. Its
# elementwise work (sigma points, differences, weights, symmetrising, the factors) is loops;
# every product the reference forms with numpy's @ is formed by the same BLAS call, np.dot
# into a buffer. That is this filter's own constraint, not a lack of loops: at alpha = 1e-3
# the weights ~1e5 multiply the rounding of h(X_i), so the rounding of a product summed in
# another order reaches the estimate: with _spread and _weighted_cov as loops, the engines
# parted by 9e-9 deg after 3000 steps of the shipped record, where with the same calls they
# agree to the last bit (tests/test_ukf.py).

#: The fields of the compiled step's :func:`workspace`, shapes in ``n`` (states), ``m``
#: (measurements), ``p`` (the 2n + 1 sigma points) and ``1`` (p - 1). Those marked ``f``
#: are flat: they hold a product whose shape follows the rows in use, as a contiguous
#: (a, b) view of their leading entries (:func:`_mat`), which BLAS takes as numpy's own.
UKF_WORKSPACE = (
    # the state, the weights (Q, the gap's, the sub-step's) and the sigma weights
    ("x", "n"), ("P", "nn"), ("Q", "nn"), ("Q_gap", "nn"), ("Qk", "nn"), ("R", "mm"),
    ("Wm1", "1"), ("Wc", "p"), ("Wc1", "1"),
    # sigma points: the symmetrised matrix and its factor, offsets, a point, h at the points
    ("sym", "nn"), ("L", "nn"), ("dX", "pn"), ("pt", "n"), ("Z", "pm"), ("dZ", "pm"),
    ("dy", "m"),
    # the update: the spread of h, the innovation, its covariance and the gain
    ("mu_z", "m"), ("innov", "m"), ("cs", "mm"),
    ("E", "f:pm"), ("EW", "f:pm"), ("ET", "f:pm"), ("S", "f:mm"), ("S2", "f:mm"),
    ("dXT", "f:n1"), ("E1W", "f:1m"), ("Pxz", "f:nm"), ("L_inv", "f:mm"), ("L_invT", "f:mm"),
    ("S_inv", "f:mm"), ("K", "f:nm"), ("KS", "f:nm"), ("KT", "f:nm"), ("KSKT", "nn"),
    ("Kv", "n"), ("x_post", "n"), ("P_post", "nn"),
    # the prediction: f at the points, their spread, the next state
    ("FX", "pn"), ("dF", "pn"), ("mu_f", "n"), ("E2", "pn"), ("E2W", "pn"), ("E2T", "np"),
    ("Pn", "nn"), ("x_next", "n"), ("P_next", "nn"), ("y_res", "m"))


def workspace(parameters, weights, state, Q_gap):
    """The compiled step's buffers for a run (:data:`UKF_WORKSPACE`, the rows in use, the
    rows the gate keeps, its memory and flags), made once per record: a one-element
    structured array (as :func:`ehf.core.recursion.workspace`, which says why), loaded with
    the state, the weights and the sigma weights."""
    n, m = parameters.n, parameters.m
    sizes = {"n": n, "m": m, "p": 2 * n + 1, "1": 2 * n}
    fields = []
    for name, spec in UKF_WORKSPACE:
        flat = spec.startswith("f:")
        shape = tuple(sizes[c] for c in spec.removeprefix("f:"))
        fields.append((name, np.float64, (int(np.prod(shape)),) if flat else shape))
    fields += [("rows", np.int64, (m,)), ("keep", np.int64, (m,)), ("memory", np.int64, (3, m)),
               ("rejected", np.uint8, (m,))]
    ws = np.zeros(1, dtype=np.dtype(fields, align=True))
    w = ws[0]
    for name, value in (("x", state.x), ("P", state.P), ("Q", parameters.Q), ("Q_gap", Q_gap),
                        ("R", parameters.R), ("Wm1", weights.Wm[1:]), ("Wc", weights.Wc),
                        ("Wc1", weights.Wc[1:])):
        w[name] = value
    return ws


def _mat(buf, a, b):
    """The leading ``a b`` entries of the flat buffer ``buf`` as a C-contiguous (a, b) view
    (compiled as a header only, :func:`ehf.core.kernel.view`)."""
    return buf[:a * b].reshape((a, b))


def _factor_into(P, sym, L):
    """:func:`factor` into buffers: ``L`` the factor of ``sym = (P + P^T) / 2`` by the same
    loops as :func:`cholesky` (so the same bits); whether it exists."""
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            sym[i, j] = 0.5 * (P[i, j] + P[j, i])
    return _cholesky_into(sym, n, L)


def _cholesky_into(a, k, L):
    """:func:`cholesky` of ``a[:k, :k]`` into ``L[:k, :k]``: the same operations in the same
    order (a division by the pivot, not a product with its inverse)."""
    for i in range(k):
        for j in range(k):
            L[i, j] = 0.0
    for j in range(k):
        d = a[j, j]
        for t in range(j):
            d -= L[j, t] * L[j, t]
        if not d > 0.0:
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, k):
            v = a[i, j]
            for t in range(j):
                v -= L[i, t] * L[j, t]
            L[i, j] = v / L[j, j]
    return True


def _tril_inverse_into(L, k, X, XT):
    """:func:`tril_inverse` of ``L[:k, :k]`` into the (k, k) ``X`` (the same operations), and
    its transpose into ``XT``."""
    for i in range(k):
        for j in range(k):
            X[i, j] = 0.0
    for j in range(k):
        X[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, k):
            v = 0.0
            for t in range(j, i):
                v -= L[i, t] * X[t, j]
            X[i, j] = v / L[i, i]
    _transpose_into(X, XT)


def _offsets_into(L, c, dX, dXT):
    """:func:`sigma_offsets` into ``dX`` (its row 0 stays zero), and ``dX[1:]^T`` into
    ``dXT`` (n, 2n)."""
    n = L.shape[0]
    for j in range(n):
        for a in range(n):
            v = c * L[a, j]
            dX[1 + j, a] = v
            dX[1 + n + j, a] = -v
            dXT[a, j] = v
            dXT[a, n + j] = -v


def _transpose_into(A, AT):
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            AT[j, i] = A[i, j]


def _spread_into(dV, Wm1, mu, E, ET):
    """:func:`_spread` into ``mu`` and ``E``: ``mu = Wm[1:] @ dV[1:]`` by the same BLAS call,
    ``E = dV - mu`` (and its transpose into ``ET``)."""
    np.dot(Wm1, dV[1:], mu)
    for i in range(dV.shape[0]):
        for a in range(dV.shape[1]):
            v = dV[i, a] - mu[a]
            E[i, a] = v
            ET[a, i] = v


def _weighted_cov_into(AT, B, W, WB, out):
    """:func:`_weighted_cov` into ``out``: ``A^T diag(W) B`` as ``(A^T) @ (W B)``, given the
    contiguous ``A^T`` (``AT``; ``W B`` is made in ``WB``), by the same BLAS call."""
    for i in range(B.shape[0]):
        for j in range(B.shape[1]):
            WB[i, j] = W[i] * B[i, j]
    np.dot(AT, WB, out)


def _update_into(ws, q, gate):
    """:func:`update` on the workspace, for the ``q`` rows present (``ws.rows``), from
    ``ws.dX``, ``ws.dZ`` and ``ws.dy``: the same operations in the same order. Leaves
    ``x_post``, ``P_post``, ``y_res`` and ``rejected`` in ``ws``; returns OK or NOT_PD (the
    innovation covariance has no factor)."""
    n = ws.x.shape[0]
    npt = ws.dX.shape[0]
    rows, innov, rejected, keep = ws.rows, ws.innov, ws.rejected, ws.keep
    mu = ws.mu_z
    np.dot(ws.Wm1, ws.dZ[1:], mu)            # _spread(dZ, Wm): its columns in use only
    for a in range(q):
        innov[a] = ws.dy[rows[a]] - mu[rows[a]]
    E, ET = _mat(ws.E, npt, q), _mat(ws.ET, q, npt)
    for i in range(npt):
        for a in range(q):
            v = ws.dZ[i, rows[a]] - mu[rows[a]]
            E[i, a] = v
            ET[a, i] = v
    S, S2 = _mat(ws.S, q, q), _mat(ws.S2, q, q)
    _weighted_cov_into(ET, E, ws.Wc, _mat(ws.EW, npt, q), S2)
    for a in range(q):
        for b in range(q):
            S2[a, b] += ws.R[rows[a], rows[b]]
    for a in range(q):
        for b in range(q):
            S[a, b] = 0.5 * (S2[a, b] + S2[b, a])
    if gate < np.inf:
        k = 0
        for a in range(q):
            if recursion.gate_rejects(innov[a], S[a, a], gate):
                rejected[rows[a]] = True
            else:
                keep[k] = a
                k += 1
        if k < q:                            # rows, innov, E, S = their kept rows
            Ek, Sk = _mat(ws.EW, npt, k), _mat(ws.S2, k, k)
            for i in range(npt):
                for t in range(k):
                    Ek[i, t] = E[i, keep[t]]
            for t in range(k):
                for u in range(k):
                    Sk[t, u] = S[keep[t], keep[u]]
            for t in range(k):
                rows[t] = rows[keep[t]]
                innov[t] = innov[keep[t]]
            q = k
            E, S = _mat(ws.E, npt, q), _mat(ws.S, q, q)
            for i in range(npt):
                for t in range(q):
                    E[i, t] = Ek[i, t]
            for t in range(q):
                for u in range(q):
                    S[t, u] = Sk[t, u]
    if q == 0:
        return OK
    Pxz = _mat(ws.Pxz, n, q)
    _weighted_cov_into(_mat(ws.dXT, n, npt - 1), E[1:], ws.Wc1, _mat(ws.E1W, npt - 1, q), Pxz)
    if not _cholesky_into(S, q, ws.cs):
        return NOT_PD
    L_inv, L_invT, S_inv = _mat(ws.L_inv, q, q), _mat(ws.L_invT, q, q), _mat(ws.S_inv, q, q)
    _tril_inverse_into(ws.cs, q, L_inv, L_invT)
    np.dot(L_invT, L_inv, S_inv)
    K, KS, KT = _mat(ws.K, n, q), _mat(ws.KS, n, q), _mat(ws.KT, q, n)
    np.dot(Pxz, S_inv, K)
    np.dot(K, innov[:q], ws.Kv)
    for i in range(n):
        ws.x_post[i] = ws.x[i] + ws.Kv[i]
    np.dot(K, S, KS)
    _transpose_into(K, KT)
    np.dot(KS, KT, ws.KSKT)
    for i in range(n):
        for j in range(n):
            ws.sym[i, j] = ws.P[i, j] - ws.KSKT[i, j]
    for i in range(n):
        for j in range(n):
            ws.P_post[i, j] = 0.5 * (ws.sym[i, j] + ws.sym[j, i])
    for a in range(q):
        ws.y_res[rows[a]] = innov[a]
    return OK


def _predict_into(ws):
    """:func:`predict` on the workspace, from f at the sigma points (``ws.FX``): the same
    operations in the same order, into ``x_next`` and ``P_next``."""
    npt, n = ws.FX.shape
    FX, dF = ws.FX, ws.dF
    for i in range(npt):
        for a in range(n):
            dF[i, a] = FX[i, a] - FX[0, a]
    _spread_into(dF, ws.Wm1, ws.mu_f, ws.E2, ws.E2T)
    for a in range(n):
        ws.x_next[a] = FX[0, a] + ws.mu_f[a]
    _weighted_cov_into(ws.E2T, ws.E2, ws.Wc, ws.E2W, ws.Pn)
    for i in range(n):
        for j in range(n):
            ws.sym[i, j] = ws.Pn[i, j] + ws.Qk[i, j]
    for i in range(n):
        for j in range(n):
            ws.P_next[i, j] = 0.5 * (ws.sym[i, j] + ws.sym[j, i])


def _finite_into(ws):
    """:func:`finite` of the step's results in the workspace."""
    n = ws.x.shape[0]
    ok = True
    for i in range(n):
        ok &= abs(ws.x_next[i]) < np.inf and abs(ws.x_post[i]) < np.inf
        for j in range(n):
            ok &= abs(ws.P_next[i, j]) < np.inf and abs(ws.P_post[i, j]) < np.inf
    return ok


def _compiled_step(p, ws, y, u, dt, s, gate, c):
    """:func:`step` on the workspace ``ws`` (:func:`workspace`) with the plain residual and
    the model's generated f and h (``_f``, ``_h``, bound by :func:`compiled_loop`): the same
    operations in the same order (:func:`factor`, :func:`sigma_offsets`, :func:`update`,
    :func:`predict`, :func:`finite`), nothing allocated. ``p`` holds the model's
    constants, ``c`` the scale of the sigma points. Returns ``(status, detail)``; leaves
    ``x_next``, ``P_next``, ``x_post``, ``P_post``, ``y_res`` and ``rejected`` in ``ws``.
    """
    n, m = N_X, N_Y                          # noqa: F821 -- bound by compiled_loop
    npt = 2 * n + 1
    x, P, rows = ws.x, ws.P, ws.rows
    q = 0
    for r in range(m):
        ws.rejected[r] = False
        ws.y_res[r] = np.nan
        if not np.isnan(y[r]):
            rows[q] = r
            q += 1
    for i in range(n):
        ws.x_post[i] = x[i]
        for j in range(n):
            ws.P_post[i, j] = P[i, j]
    if q > 0:
        if not _factor_into(P, ws.sym, ws.L):
            return NOT_PD, P_MATRIX
        _offsets_into(ws.L, c, ws.dX, _mat(ws.dXT, n, npt - 1))
        for i in range(npt):
            for a in range(n):
                ws.pt[a] = x[a] + ws.dX[i, a]
            _h(ws.pt, s, p, ws.Z[i])         # noqa: F821
        for i in range(1, npt):
            for a in range(m):
                ws.dZ[i, a] = ws.Z[i, a] - ws.Z[0, a]
        for a in range(m):
            ws.dy[a] = y[a] - ws.Z[0, a]
        if _update_into(ws, q, gate) != OK:
            return NOT_PD, INNOVATION_MATRIX
    if not _factor_into(ws.P_post, ws.sym, ws.L):
        return NOT_PD, POSTERIOR_MATRIX
    _offsets_into(ws.L, c, ws.dX, _mat(ws.dXT, n, npt - 1))
    for i in range(npt):
        for a in range(n):
            ws.pt[a] = ws.x_post[a] + ws.dX[i, a]
        _f(ws.pt, u, dt, p, ws.FX[i])        # noqa: F821
    _predict_into(ws)
    return (OK if _finite_into(ws) else NON_FINITE), 0


def _loop(p, inp, WS, gate, c, nothing, out, info):
    """The record loop of :func:`run`: :func:`_compiled_step` at every (sub-)step of the
    record ``inp`` (:data:`ehf.filters.fast.Inputs`) on the run's :func:`workspace` ``WS``
    (which holds the state, advanced in place, the weights and the gate's lock-out count,
    :func:`ehf.core.recursion.recover_from_lockout`), writing ``out``
    (:data:`ehf.filters.fast.Outputs`); stops at a failure with ``info = (status, step,
    detail)``."""
    ws = WS[0]
    n = ws.x.shape[0]
    m = ws.y_res.shape[0]
    for j in range(inp.Y.shape[0]):
        for i in range(inp.NSUB[j]):
            w = (2 * i + 1) * inp.GQ[j]      # recursion.gap_weight(i, GQ_j, Q_gap)
            for a in range(n):
                for b in range(n):
                    ws.Qk[a, b] = inp.QS[j] * ws.Q[a, b] + w * ws.Q_gap[a, b]
            y = inp.Y[j] if i == 0 else nothing
            if i == 0:
                for a in range(n):
                    out.x_prior[j, a] = ws.x[a]
            status, detail = _compiled_step(p, ws, y, inp.U[j], inp.DT[j], inp.S[j], gate, c)
            if status != OK:
                info[0], info[1], info[2] = status, j, detail
                return
            if i == 0:
                for a in range(n):
                    out.x[j, a] = ws.x_post[a]
                    out.P_diag[j, a] = ws.P_post[a, a]
                for a in range(m):
                    out.innovation[j, a] = ws.y_res[a]
                    out.rejected[j, a] = ws.rejected[a] != 0
            for a in range(n):
                ws.x[a] = ws.x_next[a]
                for b in range(n):
                    ws.P[a, b] = ws.P_next[a, b]
            if i == 0:
                out.widened[j] = recursion.recover_from_lockout(ws.P, ws.memory, y,
                                                                ws.rejected)
    info[0], info[1] = OK, inp.Y.shape[0]


_COMPILED = {}
_LOCK = threading.Lock()


def compiled_loop(model):
    """:func:`_loop` compiled with numba for ``model`` (built once per process and model).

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


_JITABLE = (_factor_into, _cholesky_into, _tril_inverse_into, _offsets_into,
            _transpose_into, _spread_into, _weighted_cov_into, _update_into, _predict_into,
            _finite_into)


def _compile(model):
    """Register the functions as jitable and make the cached dispatcher of :func:`_loop`
    bound to ``model``."""
    from ehf.core import kernel
    from ehf.filters import fast                     # the compiled overloads of ehf.core.recursion

    g = model.generated
    for fn in (g.f, g.h):
        kernel.jitable(fn)               # as ehf.filters.fast binds them: fills its buffer
    kernel.view(_mat)
    for fn in _JITABLE:
        kernel.jitable(fn, nogil=True)   # with reference counting: np.dot returns its out
    tag = g.DIGEST
    step_ = kernel.jitable(fast.rebind(_compiled_step, {"_f": g.f, "_h": g.h, "N_X": model.n,
                                                        "N_Y": model.m}, tag), nogil=True)
    return fast.cached_njit(fast.rebind(_loop, {"_compiled_step": step_}, tag), "ukf",
                            (g, recursion, sys.modules[__name__]))


def run_compiled(model, parameters, state, Y, U, S, DT, q_scale=None, substeps=None,
                 gap_q=None, Q_gap=None, progress=None, *, alpha=ALPHA, beta=BETA,
                 kappa=KAPPA):
    """:func:`run` on the compiled engine, from a record's arrays as
    :func:`ehf.filters.fast.run` takes them: ``Y`` (N, m), the inputs ``U`` and ``DT`` of f
    (``f_args = (u_k, dt_k)``), the signals ``S`` of h (``h_args = (s_k,)``), and the step
    plan. The same checks as :func:`run`, made on the arrays at once. Returns
    ``(RunResult, final State)``."""
    weights = SigmaWeights(parameters.n if isinstance(parameters, Parameters) else 1,
                           alpha, beta, kappa)
    _check_parameters(parameters, weights)
    state.check(parameters)
    if getattr(model, "generated", None) is None:
        raise ValueError("the compiled UKF runs models with generated code (CBERS-2 and "
                         "declared models, ehf.models.declare) with the plain residual "
                         "only; use engine='numpy' for other models")
    n_u, n_s = len(model.inputs), len(model.signals)
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] != parameters.m:
        raise ValueError(f"ys must have shape (N, {parameters.m}), got {Y.shape}")
    N = Y.shape[0]
    try:
        U = np.ascontiguousarray(U, dtype=float).reshape(N, n_u)
        DT = np.ascontiguousarray(DT, dtype=float).reshape(N)
        S = np.ascontiguousarray(S, dtype=float).reshape(N, n_s)
    except (TypeError, ValueError) as exc:
        raise ValueError("the compiled UKF needs f_args = [(u_k, dt_k), ...] and h_args = "
                         f"[(s_k,), ...] of the model's sizes: {exc}") from None
    for name, bad in (("f_args", ~(np.isfinite(U).all(axis=1) & np.isfinite(DT))),
                      ("h_args", ~np.isfinite(S).all(axis=1))):
        if bad.any():
            k = int(np.argmax(bad))
            args = (U[k], DT[k]) if name == "f_args" else (S[k],)
            raise ValueError(f"{name}[{k}] has non-finite entries: {args}")
    q_scale, substeps, gap_q, Q_gap = recursion.step_plan(q_scale, substeps, N, gap_q, Q_gap,
                                                          parameters.n)
    from ehf.filters import fast
    out = RunResult.kalman(N, parameters.n, parameters.m)
    loop = compiled_loop(model)
    ws = workspace(parameters, weights, state, Q_gap)
    info = np.zeros(3, dtype=np.int64)
    nothing = np.full(parameters.m, np.nan)
    Y = np.ascontiguousarray(Y)

    for sl in record_loop.chunks(N, progress, substeps):
        loop(model.p, fast.Inputs(Y[sl], U[sl], S[sl], DT[sl], q_scale[sl], substeps[sl],
                                  gap_q[sl]), ws, float(parameters.gate), weights.c, nothing,
             fast.Outputs(*(getattr(out, f)[sl] for f in fast.Outputs._fields)), info)
        if info[0] != OK:
            k = state.k + sl.start + int(info[1])
            record_loop.raise_with_partial(lambda: _raise(int(info[0]), int(info[2]), k), out,
                                           k - state.k)
    w = ws[0]
    return out, State(x=w["x"].copy(), P=w["P"].copy(), Pbar=state.Pbar, lam=state.lam,
                      k=state.k + N)


def _run_compiled(model, parameters, weights, state, ys, f_args, h_args, plan, progress):
    """The ``engine="numba"`` branch of :func:`run`: the per-step arguments as arrays, for
    :func:`run_compiled`."""
    N = ys.shape[0]
    try:
        U = np.array([np.asarray(a[0], dtype=float) for a in f_args]).reshape(N, -1)
        DT = np.array([float(a[1]) for a in f_args]).reshape(N)
        S = np.array([np.asarray(a[0], dtype=float) for a in h_args]).reshape(N, -1)
    except (TypeError, ValueError, IndexError) as exc:
        raise ValueError("the compiled UKF needs f_args = [(u_k, dt_k), ...] and h_args = "
                         f"[(s_k,), ...] of the model's sizes: {exc}") from None
    return run_compiled(model, parameters, state, ys, U, S, DT, *plan, progress,
                        alpha=weights.alpha, beta=weights.beta, kappa=weights.kappa)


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
