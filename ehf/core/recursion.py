"""The paper's Eqs. 10-15, once: the step shared by the EKF, the EHF, the SOEHF and the
a-posteriori EHF.

One-step predictor form (Silva, Kuga & Zanardi; ``docs/model.md``)::

    A_k      = P_k^-1 + H_k^T R^-1 H_k
    E_k      = A_k - gamma S_bar                       > 0                  (15)
    M_k      = I - gamma S_bar P_k + H_k^T R^-1 H_k P_k   (= E_k P_k)
    K_k      = P_k M_k^-1 H_k^T R^-1  = E_k^-1 H_k^T R^-1                  (10)
    y~_k     = y_k - h(x_k) - 1/2 sum_i e_i tr[d2h_i/dx2 Pbar_k]
    x_k+1    = f(x_k, u_k) + 1/2 sum_i e_i tr[d2f_i/dx2 Pbar_k] + F_k K_k y~_k  (11)
    P_k+1    = F_k P_k M_k^-1 F_k^T + Q = F_k E_k^-1 F_k^T + Q             (12)
    lam_k+1  = (F_k F_k^T + xi I)^-1 F_k (G_k lam_k - H_k^T R^-1 y~_k)      (13)
    Pbar_k+1 = eta Pbar_k + (1 - eta) P_k lam_k lam_k^T P_k                 (14)

The rungs of the ladder switch parts on:

* EKF (``hinf=False, second=False``): ``gamma = 0``, no Eq. 15 work at all, so
  ``E_k = A_k`` and ``K_k = P H^T (H P H^T + R)^-1``;
* EHF (``hinf=True, second=False``): Eq. 15 checked at every step, ``Pbar = 0``;
* SOEHF (``hinf=True, second=True``): all of it;
* the a-posteriori (central) EHF (``hinf=True, posterior=True``): the EHF with the gain
  ``K_k = P_k H_k^T (H_k P_k H_k^T + R)^-1 = A_k^-1 H_k^T R^-1``, the Kalman form of the
  gain with the H-infinity ``P_k`` of Eq. 12 (Hassibi, Sayed & Kailath 1999; Simon 2006,
  ch. 11). Its filtered estimate ``x_k + K_k y~_k`` is the one with the promise of Eq. 6,
  and for it Eq. 15 at every step is exactly the condition (:mod:`ehf.studies.guarantee`).

``P_k M_k^-1`` is the inverse of ``E_k``, computed from a Cholesky factor: it exists
exactly when Eq. 15 holds, and it is symmetric by construction.

Around the equations, two choices the paper leaves open: what a step does about Eq. 15
(:data:`POLICIES`; the default runs an EKF step wherever the a-priori condition lacks a
margin) and an innovation gate (:func:`innovation_gate`) that drops a measurement row
whose residual is far outside its predicted spread.

This module is the statement of the step: the reference engine (:mod:`ehf.filters`) runs
it for any model, and the notebooks show it. Beside each statement stands its compiled
twin (:func:`compiled`; ``information`` and ``information_into``, ``step`` and
``step_into``, ...), which the compiled engine (:mod:`ehf.filters.fast`) runs: the same
equation written as loops into buffers because, compiled as they stand, these small
products would spend most of a step allocating arrays and calling BLAS.
:mod:`ehf.core.kernel` hands the twins to numba, so importing this module never imports
it. ``tests/test_twins.py`` and ``tests/test_kernel.py`` hold each pair equal, function by
function and step by step. Failures are returned as status codes, not raised, so that both
engines report them with the same :func:`failure_message`.

The validated parameters of a filter are a :class:`Parameters`; its state is a
:class:`State`. Both are frozen and checked when they are made, so no engine runs on
unchecked input.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

#: What an H-infinity step does about Eq. 15 (its index is the code the kernels take; the
#: first is the default):
#:
#: * ``"guard"``: run the nominal gamma only while the a-priori condition
#:   ``P^-1 - gamma S_bar >= (gamma / GUARD) S_bar`` holds (which implies Eq. 15), else an
#:   EKF step (``gamma = 0``), flagged by ``gamma_used``;
#: * ``"bound"``: where Eq. 15 fails, run the step with ``margin * gamma_max`` and flag it;
#: * ``"ekf"``: where Eq. 15 fails, run an EKF step and flag it;
#: * ``"raise"``: where Eq. 15 fails, stop with a :class:`FilterError`.
#:
#: Why the guard (``docs/findings.md``): under ``"bound"`` a step without
#: measurements multiplies P by ``1 / (1 - margin)`` in its weakest direction, so an outage
#: makes P grow geometrically until no Cholesky factor exists; ``"ekf"`` avoids that, but the
#: next just-feasible step has ``P M^-1 = 1 / lambda_min(E)``, huge. The guard keeps
#: ``E >= (gamma / GUARD) S_bar``, so ``P M^-1`` stays bounded.
POLICIES = ("guard", "bound", "ekf", "raise")
GUARDED, BOUND, EKF_STEP, RAISE = range(4)
#: The guard's margin: the nominal gamma runs while it is below ``1 / (1 + 1/GUARD)`` of the
#: a-priori limit ``1 / lambda_max(P S_bar)``.
GUARD = 10.0
#: The innovation gate, in predicted standard deviations: a measurement row whose residual
#: exceeds ``GATE * sqrt((H P H^T + R)_ii)`` is rejected for that step and counted. Loose on
#: purpose (a Gaussian residual passes it with probability 1 - 2e-9); ``inf`` turns it off.
GATE = 6.0
#: ``G_k`` of Eq. 13, undefined in the paper: ``M_k`` (``docs/model.md``) or the identity.
G_CHOICES = ("M", "I")
#: Fraction of a step's largest feasible gamma that ``"bound"`` uses.
DEFAULT_MARGIN = 0.5
#: The paper's parameters of Eqs. 13-14 (Section 3).
PAPER_ETA, PAPER_XI, PAPER_LAMBDA0 = 0.9, 1.3, 0.1

#: The status of a step, the one table of every filter and engine (the UKF and the MEKF
#: report theirs with it too). NOT_PD names the matrix in ``detail``, an index of MATRICES.
OK, EQ15_FAILED, NOT_PD, NON_FINITE = 0, 1, 2, 3
MATRICES = ("P", "P^-1 + H^T R^-1 H", "the Eq. 15 matrix", "R", "F F^T + xi I (Eq. 13)",
            "the innovation covariance H P H^T + R", "the filtered P_post")
#: The ``detail`` of a NOT_PD failure: which matrix of MATRICES had no Cholesky factor.
(P_MATRIX, INFORMATION_MATRIX, EQ15_MATRIX, R_MATRIX, EQ13_MATRIX, INNOVATION_MATRIX,
 POSTERIOR_MATRIX) = range(len(MATRICES))
CAUSES = {OK: "ok", EQ15_FAILED: "eq15_failed", NOT_PD: "diverged", NON_FINITE: "diverged"}


class FilterError(RuntimeError):
    """A run cannot go on: the filter diverged, or Eq. 15 failed under ``infeasible="raise"``.

    Attributes
    ----------
    step : int
        Index of the step at which the run stopped.
    cause : {"diverged", "eq15_failed"}
        Why it stopped.
    partial : RunResult or None
        What the run recorded before the failing step (set by the engines' record loops).
    """

    def __init__(self, message, step, cause="diverged", partial=None):
        super().__init__(message)
        self.step = step
        self.cause = cause
        self.partial = partial


def failure_message(code, k, detail, min_eig, gamma, gamma_max):
    """The words for a step that returned status ``code`` (both engines use them)."""
    if code == EQ15_FAILED:
        return (f"Eq. 15 fails at step {k}: smallest eigenvalue of P^-1 - gamma S_bar + "
                f"H^T R^-1 H is {min_eig:.4g} for gamma = {gamma:.4g} (largest feasible gamma "
                f"at this step: {gamma_max:.4g})")
    if code == NOT_PD:
        return (f"filter diverged at step {k}: {MATRICES[int(detail)]} is not positive "
                f"definite")
    return f"filter diverged at step {k}: non-finite state or matrix"


def raise_failure(code, k, detail, min_eig, gamma, gamma_max):
    """Raise the :class:`FilterError` for a failed step."""
    raise FilterError(failure_message(code, k, detail, min_eig, gamma, gamma_max), k,
                      CAUSES[code])


@dataclass
class RunResult:
    """What a run records, one row per step.

    Attributes
    ----------
    x : ndarray, (N, n)
        Filtered estimates ``x_k + K_k y~_k``.
    P_diag : ndarray, (N, n)
        Diagonal of ``P_k M_k^-1`` (the matrix of the filtered estimate).
    eq15_min_eig : ndarray, (N,)
        Smallest eigenvalue of the Eq. 15 matrix for the nominal ``gamma`` (NaN for the EKF).
    gamma_max : ndarray, (N,)
        Largest ``gamma`` for which Eq. 15 holds at that step (``inf`` if any; NaN for the EKF).
    gamma_used : ndarray, (N,)
        The ``gamma`` the step actually used (below nominal where it was bounded).
    feasible : ndarray of bool, (N,)
        Whether Eq. 15 held with the nominal ``gamma`` (always for the EKF).
    innovation : ndarray, (N, m)
        Residual ``y~_k`` (NaN where the measurement was missing or rejected).
    rejected : ndarray of bool, (N, m)
        Measurements the innovation gate refused.
    x_prior : ndarray, (N, n)
        Predicted estimates ``x_k`` before the update with ``y_k``: the estimate whose
        error energy Eq. 6 bounds (:mod:`ehf.studies.guarantee`).
    widened : ndarray of bool, (N,)
        Whether P was widened after the step, the gate having locked the filter out
        (:func:`recover_from_lockout`).
    """

    x: np.ndarray
    P_diag: np.ndarray
    eq15_min_eig: np.ndarray
    gamma_max: np.ndarray
    gamma_used: np.ndarray
    feasible: np.ndarray
    innovation: np.ndarray
    rejected: np.ndarray
    x_prior: np.ndarray
    widened: np.ndarray

    def head(self, k):
        """The first ``k`` steps (a copy)."""
        return RunResult(**{f: getattr(self, f)[:k].copy() for f in self.__dataclass_fields__})

    @classmethod
    def empty(cls, N, n, m):
        """Uninitialised arrays for ``N`` steps of ``n`` states and ``m`` measurements."""
        return cls(x=np.empty((N, n)), P_diag=np.empty((N, n)), eq15_min_eig=np.empty(N),
                   gamma_max=np.empty(N), gamma_used=np.empty(N),
                   feasible=np.empty(N, dtype=np.bool_), innovation=np.empty((N, m)),
                   rejected=np.empty((N, m), dtype=np.bool_), x_prior=np.empty((N, n)),
                   widened=np.empty(N, dtype=np.bool_))

    @classmethod
    def kalman(cls, N, n, m):
        """:meth:`empty`, with the Eq. 15 columns of a Kalman filter filled in: no
        eigenvalue or limit (NaN), gamma 0 and every step feasible."""
        out = cls.empty(N, n, m)
        out.eq15_min_eig[:] = np.nan
        out.gamma_max[:] = np.nan
        out.gamma_used[:] = 0.0
        out.feasible[:] = True
        return out


# ----------------------------------------------------------------------------- the compiled twins

#: The sizes the loops are compiled for: the CBERS-2 model's 6 states and 4 measurements,
#: which the compiled engine checks (:func:`ehf.filters.fast.run`). Loops over sizes known
#: when compiled ran 20-25 % faster per step than the same loops over the arrays' sizes
#: (measured on the shipped record, interleaved runs); a model of other sizes runs on the
#: reference engine until the kernel is compiled per model.
N_X, N_Y = 6, 4

#: The functions the compiled engine runs, in the order defined here: ``(function, counts)``
#: (:func:`compiled`). :mod:`ehf.core.kernel` hands them to numba.
COMPILED = []


def compiled(of=None, counts=False):
    """Mark a function of this module for the compiled engine.

    Such a function is one of the equations above it written for the machine: loops into
    buffers made once per record, at the sizes :data:`N_X` and :data:`N_Y`. Compiled as
    they stand, the numpy statements would allocate a small array for nearly every product
    and hand each ``@`` to BLAS, whose call costs more than a 6x6 product. It is compiled
    by :mod:`ehf.core.kernel` (numba), never called from Python.

    Parameters
    ----------
    of : function or tuple of functions, optional
        The statement (or statements) whose values it computes: its twin, which
        ``tests/test_twins.py`` holds it equal to on random inputs. None for a helper.
    counts : bool
        Compile it with numba's reference counting: only for the few that allocate
        (:data:`ehf.core.kernel.JITABLE` says why the others go without).
    """
    def mark(fn):
        fn.twin_of = of if of is None or isinstance(of, tuple) else (of,)
        COMPILED.append((fn, counts))
        return fn
    return mark


# ----------------------------------------------------------------------------- linear algebra

def cholesky(a):
    """Lower Cholesky factor of a symmetric matrix and whether it is positive definite.

    :mod:`ehf.filters.fast` compiles its own fixed-size version of this function (same contract).
    """
    if not np.all(np.isfinite(a)):
        return np.zeros_like(a), False
    try:
        return np.linalg.cholesky(a), True
    except np.linalg.LinAlgError:
        return np.zeros_like(a), False


def tril_inverse(L):
    """Inverse of a lower-triangular matrix (compiled separately by :mod:`ehf.filters.fast`)."""
    return np.linalg.inv(L)


def cholesky_by_loops(a):
    """:func:`cholesky` written as loops: the version :mod:`ehf.filters.fast` compiles in its place,
    and the one the UKF uses in both engines (:mod:`ehf.filters.ukf` says why)."""
    n = a.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:           # also false for NaN
            return L, False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = a[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    return L, True


@compiled(of=cholesky)
def factor_into(a, k, L):
    """Lower Cholesky factor of ``a[:k, :k]`` into ``L[:k, :k]`` (zeros above the diagonal);
    whether ``a`` is positive definite. :func:`cholesky_by_loops`.

    ``a`` may be ``L`` itself (the factor then replaces the lower triangle)."""
    for j in range(k):
        d = a[j, j]
        for q in range(j):
            d -= L[j, q] * L[j, q]
        if not d > 0.0:                  # also false for NaN
            return False
        d = np.sqrt(d)
        L[j, j] = d
        r = 1.0 / d
        for i in range(j + 1, k):
            v = a[i, j]
            for q in range(j):
                v -= L[i, q] * L[j, q]
            L[i, j] = v * r
        for i in range(j):
            L[i, j] = 0.0
    return True


@compiled(of=cholesky)
def positive_definite(a, G, r):
    """Whether the symmetric ``a`` (n x n) is positive definite, :func:`cholesky`'s verdict,
    where its factor is not used: from the pivots of ``a = L D L^T``, which need no square
    root (``G`` holds ``L D`` below its diagonal and ``L^T`` above it, ``r`` the pivots'
    inverses). A Cholesky factor waits at each column for a square root and then a
    division, this for the division only."""
    n = N_X
    for j in range(n):
        d = a[j, j]
        for q in range(j):
            d -= G[j, q] * G[q, j]
        if not d > 0.0:                      # also false for NaN
            return False
        r[j] = 1.0 / d
        for i in range(j + 1, n):
            v = a[i, j]
            for q in range(j):
                v -= G[i, q] * G[q, j]
            G[i, j] = v
            G[j, i] = v * r[j]
    return True


def tril_inverse_by_loops(L):
    """:func:`tril_inverse` by forward substitution, as loops (see :func:`cholesky_by_loops`)."""
    n = L.shape[0]
    X = np.zeros((n, n))
    for j in range(n):
        X[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= L[i, k] * X[k, j]
            X[i, j] = v / L[i, i]
    return X


@compiled(of=tril_inverse)
def tril_inverse_into(L, k, L_inv):
    """``L_inv = L^-1`` of the lower-triangular ``L[:k, :k]``, by forward substitution.
    :func:`tril_inverse_by_loops`."""
    for j in range(k):
        L_inv[j, j] = 1.0 / L[j, j]
    for j in range(k):
        for i in range(j):
            L_inv[i, j] = 0.0
        for i in range(j + 1, k):
            v = 0.0
            for q in range(j, i):
                v -= L[i, q] * L_inv[q, j]
            L_inv[i, j] = v * L_inv[i, i]


def spd_inverse_from_factor(L_inv):
    """``A^-1 = L^-T L^-1`` from the inverse of the Cholesky factor ``L`` of ``A``."""
    return np.ascontiguousarray(L_inv.T) @ L_inv


@compiled(of=spd_inverse_from_factor)
def spd_inverse_into(L_inv, k, out):
    """``out = L^-T L^-1``: the inverse of ``L L^T`` from ``L_inv = L^-1`` (leading ``k x k``).
    :func:`spd_inverse_from_factor`."""
    for i in range(k):
        for j in range(i, k):
            v = 0.0
            for q in range(j, k):
                v += L_inv[q, i] * L_inv[q, j]
            out[i, j] = v
            out[j, i] = v


@compiled(of=(cholesky, tril_inverse, spd_inverse_from_factor))
def sweep_inverse_into(a, B, c):
    """``B = a^-1`` of the symmetric ``a`` (n x n), and whether ``a`` is positive definite
    (:func:`cholesky`'s verdict), where :func:`step` forms an inverse from a Cholesky
    factor: n sweeps of ``a`` (Gauss-Jordan elimination kept symmetric; ``c`` scratch).

    Sweep k divides by the pivot ``B_kk``, the k-th pivot of ``a = L D L^T``, so every
    pivot is positive exactly when ``a`` is positive definite; and after all n, ``B`` is
    ``-a^-1``. The same inverse, to rounding (``eps cond(a)``), as a factor, its
    triangular inverse and their product, which wait at each column of each of the three
    for a square root or a division: the sweeps' updates are independent of each other,
    and each waits only for its pivot. Works on the upper triangle, ``B`` symmetric on
    return."""
    n = N_X
    for i in range(n):
        for j in range(i, n):
            B[i, j] = a[i, j]
    for k in range(n):
        d = B[k, k]
        if not d > 0.0:                      # also false for NaN
            return False
        r = 1.0 / d
        for i in range(k):
            c[i] = B[i, k]
        for i in range(k + 1, n):
            c[i] = B[k, i]
        for i in range(n):
            if i != k:
                f = c[i] * r
                for j in range(i, n):
                    if j != k:
                        B[i, j] -= f * c[j]
        for i in range(k):
            B[i, k] = c[i] * r
        for i in range(k + 1, n):
            B[k, i] = c[i] * r
        B[k, k] = -r
    for i in range(n):
        for j in range(i, n):
            v = -B[i, j]
            B[i, j] = v
            B[j, i] = v
    return True


@compiled()
def invert_factor_into(L, k, L_inv, out):
    """``out = (L L^T)^-1``, with ``L_inv = L^-1`` on the way (leading ``k x k`` blocks)."""
    tril_inverse_into(L, k, L_inv)
    spd_inverse_into(L_inv, k, out)


@compiled()
def finite_matrix(a):
    """Whether every entry of the matrix ``a`` is finite."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not np.isfinite(a[i, j]):
                return False
    return True


def trace_terms(hessians, rows, Pbar):
    """``tr[d2v_i/dx2 Pbar]`` for the components ``rows``: the second-order terms of Eq. 11."""
    out = np.empty(rows.size)
    PbarT = np.ascontiguousarray(Pbar.T)
    for a in range(rows.size):
        out[a] = np.sum(hessians[rows[a]] * PbarT)
    return out


@compiled(of=trace_terms)
def trace_terms_into(hessians, entries, count, Pbar, out):
    """``out[i] = tr[hessians[i] Pbar]`` for every component i: the second-order terms of
    Eq. 11 (:func:`trace_terms`), summed over the entries ``(i, j, k)`` of
    ``entries[:count]`` only, the structural non-zeros of the Hessians (those the model's
    generated code writes, :func:`ehf.filters.fast.written_entries`; every entry where
    nothing is known, :func:`workspace`). CBERS-2's Hessians have 29 of their 360."""
    for i in range(out.shape[0]):
        out[i] = 0.0
    for t in range(count):
        i, j, k = entries[t, 0], entries[t, 1], entries[t, 2]
        out[i] += hessians[i, j, k] * Pbar[k, j]


# ----------------------------------------------------------------------------- the equations

def available_rows(y):
    """Indices of the measurements present at this step (NaN = missing)."""
    rows = np.empty(y.size, dtype=np.int64)
    q = 0
    for a in range(y.size):
        if not np.isnan(y[a]):
            rows[q] = a
            q += 1
    return rows[:q]


def residual(y, hx, hH, Pbar, rows, second):
    """``y~_k`` of Eq. 11 on the available ``rows``, with the second-order term when asked."""
    y_res = np.empty(rows.size)
    for a in range(rows.size):
        y_res[a] = y[rows[a]] - hx[rows[a]]
    if second and rows.size > 0:
        y_res -= 0.5 * trace_terms(hH, rows, Pbar)
    return y_res


def gate_rejects(res, spread, gate):
    """The innovation gate's rule, for every filter and engine: a residual ``res`` is
    rejected where it exceeds ``gate`` predicted standard deviations ``sqrt(spread)``
    (False for a NaN residual, and always where ``gate = inf``, off)."""
    return res * res > gate * gate * spread


def gated(rows, y_res, spread, gate, rejected):
    """The positions in ``rows`` that the gate keeps, given each row's residual and
    predicted variance ``spread``; the rows it refuses are flagged in ``rejected`` (m,)."""
    keep = np.empty(rows.size, dtype=np.int64)
    q = 0
    for a in range(rows.size):
        if gate_rejects(y_res[a], spread[a], gate):
            rejected[rows[a]] = True
        else:
            keep[q] = a
            q += 1
    return keep[:q]


def innovation_gate(rows, y_res, H, R, P, gate):
    """Drop the ``rows`` whose residual exceeds ``gate`` predicted standard deviations.

    The predicted variance of row i is ``(H P H^T + R)_ii``. Returns the kept rows, their
    residuals and a flag per measurement (m,) that is True where a row was rejected.
    """
    rejected = np.zeros(R.shape[0], dtype=np.bool_)
    spread = np.empty(rows.size)
    for a in range(rows.size):
        r = rows[a]
        spread[a] = H[r] @ P @ H[r] + R[r, r]
    keep = gated(rows, y_res, spread, gate, rejected)
    return rows[keep], y_res[keep], rejected


@compiled(of=(available_rows, residual, innovation_gate))
def select_rows(ws, y, second, gate, need_HP):
    """The rows in use: present (not NaN) and passed by the gate, into ``ws.rows``; their
    residual ``y~`` (Eq. 11, with the second-order term when ``second``) into ``ws.y_res``,
    the gate's flags into ``ws.rejected``, and ``ws.H_k``, ``ws.R_k``. Returns their number
    q. :func:`available_rows`, :func:`residual` and :func:`innovation_gate`.

    Reads the model's ``ws.hx``, ``ws.H``, ``ws.hH`` and ``ws.R``, ``ws.P``, ``ws.Pbar``.
    The gate's spread of row r is ``R_rr + (H P)_r H_r^T``; the rows ``(H P)_r`` of the rows
    in use are kept in ``ws.HP`` (q x n), where the gate is on or ``need_HP`` asks for them
    (the Kalman form of the gain, :func:`covariance_form`, uses them)."""
    n, m = N_X, N_Y
    hx, H, R, P = ws.hx, ws.H, ws.R, ws.P
    rows, y_res, rejected, H_k, R_k, HP = ws.rows, ws.y_res, ws.rejected, ws.H_k, ws.R_k, ws.HP
    gated = gate < np.inf
    if second:
        trace_terms_into(ws.hH, ws.hH_entries, ws.hH_count, ws.Pbar, ws.tr_h)
    q = 0
    for r in range(m):
        rejected[r] = False
        if np.isnan(y[r]):
            continue
        res = y[r] - hx[r]
        if second:
            res -= 0.5 * ws.tr_h[r]
        if gated or need_HP:
            spread = R[r, r]
            for i in range(n):                  # (H P)_r
                Ph = 0.0
                for j in range(n):
                    Ph += H[r, j] * P[j, i]
                HP[q, i] = Ph
                spread += H[r, i] * Ph
            if gated and gate_rejects(res, spread, gate):
                rejected[r] = True
                continue
        rows[q] = r
        y_res[q] = res
        q += 1
    for a in range(q):
        for j in range(n):
            H_k[a, j] = H[rows[a], j]
        for b in range(q):
            R_k[a, b] = R[rows[a], rows[b]]
    return q


def information(P_inv, H, R_inv):
    """``A_k = P_k^-1 + H_k^T R^-1 H_k``, and ``H_k^T R^-1`` (Eqs. 10, 12 and 15)."""
    HtRinv = np.ascontiguousarray(H.T) @ R_inv
    return P_inv + HtRinv @ H, HtRinv


@compiled(of=information)
def information_into(P_inv, H_k, R_inv, q, HtRinv, A):
    """``A_k = P_k^-1 + H_k^T R^-1 H_k`` and ``H_k^T R^-1`` (Eqs. 10, 12 and 15).
    :func:`information`."""
    n = N_X
    for i in range(n):
        for b in range(q):
            v = 0.0
            for c in range(q):
                v += H_k[c, i] * R_inv[c, b]
            HtRinv[i, b] = v
    for i in range(n):
        for j in range(n):
            v = P_inv[i, j]
            for b in range(q):
                v += HtRinv[i, b] * H_k[b, j]
            A[i, j] = v


@compiled()
def information_factor(A, L, A_factor_inv):
    """``A_factor_inv = L^-1`` of ``A = L L^T``: OK, NOT_PD (no factor; detail 1) or
    NON_FINITE (the inverse overflowed; detail 0), the checks of :func:`step`."""
    if not factor_into(A, N_X, L):
        return NOT_PD
    tril_inverse_into(L, N_X, A_factor_inv)
    if not finite_matrix(A_factor_inv):
        return NON_FINITE
    return OK


@compiled()
def information_inverse(A, A_inv, c):
    """``A_inv = A^-1`` by :func:`sweep_inverse_into`: OK, NOT_PD (A is not positive
    definite; detail 1) or NON_FINITE (the inverse overflowed; detail 0), the checks
    :func:`step` makes of A's factor, where the factor itself is not needed."""
    if not sweep_inverse_into(A, A_inv, c):
        return NOT_PD
    if not finite_matrix(A_inv):
        return NON_FINITE
    return OK


def eq15_check(A, A_factor_inv, gamma, S_bar, s_scalar):
    """Eq. 15: smallest eigenvalue of ``A - gamma S_bar`` and the largest feasible gamma.

    ``gamma_max = 1 / lambda_max(A^-1 S_bar)`` (``inf`` when S_bar weights nothing that A
    does not dominate). When ``S_bar = s I`` (``s_scalar = s > 0``), one eigenvalue problem
    gives both: ``lambda_min(A) - gamma s`` and ``lambda_min(A) / s``.
    """
    if s_scalar > 0.0:
        a_min = np.linalg.eigvalsh(A).min()
        return a_min - gamma * s_scalar, a_min / s_scalar
    W = A_factor_inv @ S_bar @ np.ascontiguousarray(A_factor_inv.T)
    top = np.linalg.eigvalsh(W).max()
    gamma_max = np.inf if top <= 0.0 else 1.0 / top
    return np.linalg.eigvalsh(A - gamma * S_bar).min(), gamma_max


@compiled(of=eq15_check)
def eq15_check_into(A, A_factor_inv, gamma, S_bar, s_scalar, W, T, d, c):
    """Eq. 15: smallest eigenvalue of ``A - gamma S_bar`` and the largest feasible gamma,
    by :func:`smallest_eigenvalue`. :func:`eq15_check`."""
    n = N_X
    if s_scalar > 0.0:                       # A is positive definite: lambda_min > 0
        a_min = smallest_eigenvalue(A, 0.0, T, d, c)
        return a_min - gamma * s_scalar, a_min / s_scalar
    for i in range(n):                       # W = -(L^-1 S_bar L^-T), so that its smallest
        for j in range(n):                   # eigenvalue is minus the largest of Eq. 15's
            v = 0.0
            for a in range(n):
                for b in range(n):
                    v += A_factor_inv[i, a] * S_bar[a, b] * A_factor_inv[j, b]
            W[i, j] = -v
    trace = 0.0
    for i in range(n):
        trace -= W[i, i]
    top = -smallest_eigenvalue(W, -trace, T, d, c)     # S_bar >= 0: in [0, trace]
    gamma_max = np.inf if top <= 0.0 else 1.0 / top
    bound = np.inf                           # Gershgorin: below every eigenvalue
    for i in range(n):
        for j in range(n):
            W[i, j] = A[i, j] - gamma * S_bar[i, j]
    for i in range(n):
        r = 0.0
        for j in range(n):
            if j != i:
                r += abs(W[i, j])
        bound = min(bound, W[i, i] - r)
    return smallest_eigenvalue(W, bound, T, d, c), gamma_max


@compiled()
def tridiagonal(A, T, d, c):
    """Householder reduction of the symmetric ``A`` to a tridiagonal matrix with the same
    eigenvalues: its diagonal into ``d`` and its squared off-diagonal into ``c`` (``T`` is
    scratch)."""
    n = N_X
    for i in range(n):
        for j in range(n):
            T[i, j] = A[i, j]
    v, p = d, c                  # scratch until d and c are written, below
    for k in range(n - 2):
        s = 0.0
        for i in range(k + 1, n):
            s += T[i, k] * T[i, k]
        if s == 0.0:
            T[k + 1, k] = 0.0
            continue
        alpha = -np.sqrt(s) if T[k + 1, k] > 0.0 else np.sqrt(s)
        for i in range(k + 1, n):
            v[i] = T[i, k]
        v[k + 1] -= alpha
        vv = 0.0
        for i in range(k + 1, n):
            vv += v[i] * v[i]
        beta = 2.0 / vv
        for i in range(k + 1, n):            # p = beta A v, then p - (beta v^T p / 2) v
            t = 0.0
            for j in range(k + 1, n):
                t += T[i, j] * v[j]
            p[i] = beta * t
        K = 0.0
        for i in range(k + 1, n):
            K += v[i] * p[i]
        K *= 0.5 * beta
        for i in range(k + 1, n):
            p[i] -= K * v[i]
        for i in range(k + 1, n):            # A <- H A H = A - v p^T - p v^T
            for j in range(k + 1, n):
                T[i, j] -= v[i] * p[j] + p[i] * v[j]
        T[k + 1, k] = alpha
    for k in range(n - 1):
        c[k] = T[k + 1, k] * T[k + 1, k]
    for i in range(n):
        d[i] = T[i, i]


#: Laguerre iterations :func:`smallest_eigenvalue` makes before it asks LAPACK (3 to 5 do
#: on the shipped records).
EIG_MOST = 20


@compiled()
def smallest_eigenvalue(A, start, T, d, c):
    """``lambda_min`` of the symmetric ``A``, given ``start <= lambda_min``: Eq. 15's
    eigenvalue without an eigenvalue problem.

    :func:`tridiagonal`, then Laguerre's iteration on the characteristic polynomial,
    evaluated by its three-term recurrence. From below the smallest root of a polynomial
    whose roots are all real, Laguerre's iterates rise to it without passing it, cubically
    once near; the iteration stops when a step is below ``1e-13`` of the value or no
    longer shrinks (rounding). About 0.4 us here, against 1.7 us for LAPACK through numba;
    the two agree to the accuracy of either, about ``eps cond(A)`` relative (``tests/
    test_kernel.py``). After :data:`EIG_MOST` iterations, or where the polynomial overflows,
    LAPACK decides.
    """
    n = N_X
    tridiagonal(A, T, d, c)
    x = start
    previous = np.inf
    for _ in range(EIG_MOST):
        p0, p1 = 1.0, d[0] - x               # p, p' and p'' of det(T_k - x I), k = 1..n
        dp0, dp1 = 0.0, -1.0
        ddp0, ddp1 = 0.0, 0.0
        for k in range(1, n):
            a = d[k] - x
            p0, p1 = p1, a * p1 - c[k - 1] * p0
            dp0, dp1 = dp1, -p0 + a * dp1 - c[k - 1] * dp0
            ddp0, ddp1 = ddp1, -2.0 * dp0 + a * ddp1 - c[k - 1] * ddp0
        if p1 == 0.0:
            return x
        G = dp1 / p1
        H = G * G - ddp1 / p1
        root = np.sqrt(max(0.0, (n - 1) * (n * H - G * G)))
        step = -n / (G - root if G < 0.0 else G + root)
        if not np.isfinite(step):            # the polynomial overflowed: LAPACK decides
            break
        if not abs(step) < previous:
            return x
        x += step
        previous = abs(step)
        if previous <= 1e-13 * abs(x):
            return x
    return lapack_smallest(A)


@compiled(counts=True)  # LAPACK allocates: with reference counting
def lapack_smallest(A):
    """``lambda_min`` of the symmetric ``A`` by LAPACK: :func:`smallest_eigenvalue`'s fallback."""
    return np.linalg.eigvalsh(A)[0]


def gain(PM_inv, HtRinv):
    """Eq. 10: ``K_k = P_k M_k^-1 H_k^T R^-1``."""
    return PM_inv @ HtRinv


@compiled(of=(information, gain))
def covariance_form(ws, q, with_PM):
    """The EKF's ``K y~`` and ``P M^-1`` (Eqs. 10, 12 at gamma = 0; ``K`` itself is used
    only as ``K y~``) by the matrix inversion lemma, ``K = P H^T S^-1`` and ``P M^-1 = P -
    K H P`` with ``S = H P H^T + R``: one q x q factor ``S = L L^T`` instead of two 6 x 6
    ones, and no inverse: with ``V = L^-1 H P`` and ``z = L^-1 y~``, ``K y~ = V^T z`` and
    ``P M^-1 = P - V^T V``. Into ``ws.Ky`` and, where ``with_PM``, ``ws.PM_inv``. The EKF
    rung of :func:`step`, and the a-posteriori rung's gain.

    Reads ``ws.HP`` (``H P`` of the rows in use, :func:`select_rows`), which becomes V, and
    ``ws.H_k``, ``ws.R_k``, ``ws.y_res``. False where ``H P H^T + R`` has no Cholesky
    factor."""
    n = N_X
    HP, H_k, R_k, S, z, y_res = ws.HP, ws.H_k, ws.R_k, ws.S, ws.z, ws.y_res
    for a in range(q):                       # S = H P H^T + R (lower triangle)
        for b in range(a + 1):
            v = R_k[a, b]
            for c in range(n):
                v += HP[a, c] * H_k[b, c]
            S[a, b] = v
    if q > 0 and not factor_into(S, q, S):   # S = L L^T, L in place
        return False
    for a in range(q):                       # V = L^-1 H P, z = L^-1 y~
        d = 1.0 / S[a, a]
        v = y_res[a]
        for c in range(a):
            v -= S[a, c] * z[c]
        z[a] = v * d
        for j in range(n):
            v = HP[a, j]
            for c in range(a):
                v -= S[a, c] * HP[c, j]
            HP[a, j] = v * d
    P, Ky, PM = ws.P, ws.Ky, ws.PM_inv
    for i in range(n):                       # K y~ = V^T z
        v = 0.0
        for a in range(q):
            v += HP[a, i] * z[a]
        Ky[i] = v
    if with_PM:
        for i in range(n):                   # P M^-1 = P - V^T V
            for j in range(i, n):
                v = P[i, j]
                for a in range(q):
                    v -= HP[a, i] * HP[a, j]
                PM[i, j] = v
                PM[j, i] = v
    return True


def predicted_state(fx, F, K, y_res, fH, Pbar, second):
    """Eq. 11: ``x_k+1 = f(x_k) + 1/2 sum_i e_i tr[d2f_i/dx2 Pbar_k] + F_k K_k y~_k``."""
    x_next = fx + F @ (K @ y_res)
    if second:
        x_next += 0.5 * trace_terms(fH, np.arange(fx.size), Pbar)
    return x_next


@compiled(of=predicted_state)
def predicted_state_into(ws, second):
    """Eq. 11, ``x_k+1 = f(x_k) + 1/2 sum_i e_i tr[d2f_i/dx2 Pbar_k] + F_k K_k y~_k``, and the
    filtered ``x_k + K_k y~_k``, from ``ws.Ky = K_k y~_k``, into ``ws.x_next`` and
    ``ws.x_post``. :func:`predicted_state`."""
    n = N_X
    x, fx, F, Ky, x_post, x_next = ws.x, ws.fx, ws.F, ws.Ky, ws.x_post, ws.x_next
    for i in range(n):
        x_post[i] = x[i] + Ky[i]
    for i in range(n):
        v = 0.0
        for j in range(n):
            v += F[i, j] * Ky[j]
        x_next[i] = fx[i] + v
    if second:
        trace_terms_into(ws.fH, ws.fH_entries, ws.fH_count, ws.Pbar, ws.tr_f)
        for i in range(n):
            x_next[i] += 0.5 * ws.tr_f[i]


def predicted_matrix(F, PM_inv, Q):
    """Eq. 12: ``P_k+1 = F_k P_k M_k^-1 F_k^T + Q``, symmetrised against rounding."""
    P_next = F @ PM_inv @ np.ascontiguousarray(F.T) + Q
    return 0.5 * (P_next + P_next.T)


@compiled(of=predicted_matrix)
def predicted_matrix_into(F, PM_inv, Q, T, P_next):
    """Eq. 12: ``P_k+1 = F_k P_k M_k^-1 F_k^T + Q``, symmetric by construction.
    :func:`predicted_matrix`."""
    n = N_X
    for i in range(n):
        for j in range(n):
            v = 0.0
            for c in range(n):
                v += F[i, c] * PM_inv[c, j]
            T[i, j] = v
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for c in range(n):
                v += T[i, c] * F[j, c]
            v += Q[i, j]
            P_next[i, j] = v
            P_next[j, i] = v


def multiplier(F, G, lam, HtRinv, y_res, xi):
    """Eq. 13: ``lam_k+1 = (F_k F_k^T + xi I)^-1 F_k (G_k lam_k - H_k^T R^-1 y~_k)``.

    ``F F^T + xi I`` is positive definite for any finite F, so it is solved by Cholesky;
    returns ``(lam_next, ok)``, with ``ok`` False where rounding has made it indefinite.
    """
    n = lam.size
    c, ok = cholesky(F @ np.ascontiguousarray(F.T) + xi * np.eye(n))
    if not ok:
        return lam, False
    c_inv = tril_inverse(c)
    return spd_inverse_from_factor(c_inv) @ (F @ (G @ lam - HtRinv @ y_res)), True


@compiled()
def matrix_vector(M, v, out):
    """``out = M v`` for an n x n ``M``."""
    n = N_X
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * v[j]
        out[i] = s


@compiled(of=multiplier)
def multiplier_into(ws, F, lam, g, S_bar, G_is_M, xi, q):
    """Eq. 13: ``lam_k+1 = (F F^T + xi I)^-1 F (G_k lam_k - H_k^T R^-1 y~_k)``, with
    ``G_k = M_k = I - g S_bar P + H^T R^-1 H P`` or I; False where ``F F^T + xi I`` has no
    Cholesky factor. :func:`multiplier`.

    ``M_k lam_k`` is had from vectors, as ``lam + H^T R^-1 (H Pl) - g S_bar Pl`` with
    ``Pl = P_k lam_k`` (``ws.Pl``, which Eq. 14 uses too): the matrix ``M_k`` is never
    formed. Reads ``ws.HtRinv``, ``ws.H_k`` and ``ws.y_res``; the result is ``ws.lam_next``
    (``ws.r``, ``ws.w``, ``ws.rhs``, ``ws.FFt`` and ``ws.L`` are scratch)."""
    n = N_X
    Pl, HtRinv, H_k, y_res, lam_next = ws.Pl, ws.HtRinv, ws.H_k, ws.y_res, ws.lam_next
    r, w, rhs, FFt, L = ws.r, ws.w, ws.rhs, ws.FFt, ws.L
    for b in range(q):                       # r = H P lam - y~ (G = M), or -y~
        r[b] = -y_res[b]
    if G_is_M:
        for b in range(q):
            v = 0.0
            for j in range(n):
                v += H_k[b, j] * Pl[j]
            r[b] += v
    for i in range(n):                       # w = G lam - H^T R^-1 y~
        v = lam[i]
        for b in range(q):
            v += HtRinv[i, b] * r[b]
        if G_is_M:
            s = 0.0
            for j in range(n):
                s += S_bar[i, j] * Pl[j]
            v -= g * s
        w[i] = v
    matrix_vector(F, w, rhs)                 # rhs = F w
    for i in range(n):                       # F F^T + xi I
        for j in range(i, n):
            v = 0.0
            for c in range(n):
                v += F[i, c] * F[j, c]
            if i == j:
                v += xi
            FFt[i, j] = v
            FFt[j, i] = v
    if not sweep_inverse_into(FFt, L, w):    # (F F^T + xi I)^-1 into L
        return False
    matrix_vector(L, rhs, lam_next)
    return True


def quadratic_error(eta, Pbar, P, lam):
    """Eq. 14: ``Pbar_k+1 = eta Pbar_k + (1 - eta) P_k lam_k lam_k^T P_k``."""
    Pl = P @ lam
    return eta * Pbar + (1.0 - eta) * np.outer(Pl, Pl)


@compiled(of=quadratic_error)
def quadratic_error_into(eta, Pbar, Pl, Pbar_next):
    """Eq. 14: ``Pbar_k+1 = eta Pbar_k + (1 - eta) P_k lam_k lam_k^T P_k``, given
    ``Pl = P_k lam_k``. :func:`quadratic_error`."""
    n = N_X
    for i in range(n):
        for j in range(n):
            Pbar_next[i, j] = eta * Pbar[i, j] + (1.0 - eta) * (Pl[i] * Pl[j])


def prior_allows(P_inv, gamma, S_bar):
    """Whether ``P^-1 - gamma S_bar > 0``: gamma below the a-priori limit, the largest gamma
    for which a step without measurements meets Eq. 15, ``1 / lambda_max(P S_bar)``.

    A Cholesky factor exists exactly when the matrix is positive definite, so no eigenvalue
    problem is needed for the decision.
    """
    return cholesky(P_inv - gamma * S_bar)[1]


@compiled(of=prior_allows)
def shifted_factor_exists(a, shift, S_bar, L):
    """Whether ``a - shift S_bar`` is positive definite; its factor is left in ``L``.
    With ``a = P^-1``: :func:`prior_allows`."""
    n = N_X
    for i in range(n):
        for j in range(n):
            L[i, j] = a[i, j] - shift * S_bar[i, j]
    return factor_into(L, n, L)


def eq15_policy(policy, feasible, prior_ok, gamma, gamma_max, margin):
    """The gamma a step uses under the Eq. 15 ``policy`` (:data:`POLICIES`), or :data:`STOP`.

    ``feasible``: Eq. 15 holds at the nominal ``gamma``; ``prior_ok``: the guard's a-priori
    test passed (only read by ``"guard"``); ``gamma_max`` and ``margin``: ``"bound"``'s. Both
    engines decide here, so the policies are stated once.
    """
    if policy == GUARDED:
        return gamma if prior_ok else 0.0
    if feasible:
        return gamma
    if policy == RAISE:
        return STOP
    return margin * gamma_max if policy == BOUND else 0.0


#: What :func:`eq15_policy` returns where the step must stop (``"raise"``).
STOP = -1.0


class ModelAt(NamedTuple):
    """The model's values at ``x_k``, as a step takes them: ``f(x_k, u_k)`` (n,), ``F_k``
    (n, n) and the Hessians of f (n, n, n; read only by a second-order filter), ``h(x_k)``
    (m,), ``H_k`` (m, n) and the Hessians of h (m, n, n)."""

    fx: np.ndarray
    F: np.ndarray
    fH: np.ndarray
    hx: np.ndarray
    H: np.ndarray
    hH: np.ndarray


class Step(NamedTuple):
    """What :func:`step` returns: ``status`` (OK, EQ15_FAILED, NOT_PD or NON_FINITE, with
    ``detail``; then the state fields hold the unchanged state), the next state, the
    filtered estimate ``x_post = x_k + K_k y~_k`` and its matrix ``P_post = P_k M_k^-1``,
    ``y_res`` (m,, NaN in unused rows), Eq. 15's ``min_eig`` and ``gamma_max`` (NaN for the
    EKF), the ``gamma_used``, ``feasible`` (Eq. 15 at the nominal gamma) and the rows the
    gate ``rejected`` (m,)."""

    status: int
    detail: int
    x_next: np.ndarray
    P_next: np.ndarray
    Pbar_next: np.ndarray
    lam_next: np.ndarray
    x_post: np.ndarray
    P_post: np.ndarray
    y_res: np.ndarray
    min_eig: float
    gamma_max: float
    gamma_used: float
    feasible: bool
    rejected: np.ndarray


def step(x, P, Pbar, lam, y, at, Q, R, S_bar, cfg):
    """One step of Eqs. 10-15 from the model's values at ``x_k``.

    Parameters
    ----------
    x, P, Pbar, lam : ndarray
        State at step k: ``x_k`` (n,), ``P_k``, ``Pbar_k`` (n, n), ``lam_k`` (n,).
    y : ndarray, (m,)
        Measurement, NaN where missing.
    at : ModelAt
        The model's values at ``x_k``.
    Q, R, S_bar : ndarray
        The step's process weight, the measurement weight and Eq. 15's error weight.
    cfg : numpy.record
        The filter's scalar parameters (:data:`CONFIG`, :attr:`Parameters.config`): the
        rung (``hinf``, ``second``), Eq. 15 (``gamma``, ``s_scalar``, ``policy``,
        ``margin``), Eqs. 13-14 (``G_is_M``, ``eta``, ``xi``) and the innovation ``gate``.

    Returns
    -------
    Step
    """
    n, m = x.size, y.size
    rows = available_rows(y)
    y_res = residual(y, at.hx, at.hH, Pbar, rows, cfg.second)
    rejected = np.zeros(m, dtype=np.bool_)
    if cfg.gate < np.inf and rows.size > 0:
        rows, y_res, rejected = innovation_gate(rows, y_res, at.H, R, P, cfg.gate)
    nan = np.nan

    def stopped(status, detail, min_eig=nan, gamma_max=nan, g=0.0, feasible=False):
        return Step(status, detail, x, P, Pbar, lam, x, P, np.full(m, nan), min_eig, gamma_max,
                    g, feasible, rejected)

    q = rows.size
    H_k = np.empty((q, n))
    R_k = np.empty((q, q))
    for a in range(q):
        H_k[a] = at.H[rows[a]]
        for b in range(q):
            R_k[a, b] = R[rows[a], rows[b]]
    R_inv = np.zeros((q, q))
    if q > 0:
        cr, ok = cholesky(R_k)
        if not ok:
            return stopped(NOT_PD, R_MATRIX)
        R_inv = spd_inverse_from_factor(tril_inverse(cr))

    c, ok = cholesky(P)
    if not ok:
        return stopped(NOT_PD, P_MATRIX)
    P_inv = spd_inverse_from_factor(tril_inverse(c))
    A, HtRinv = information(P_inv, H_k, R_inv)
    ca, ok = cholesky(A)
    if not ok:
        return stopped(NOT_PD, INFORMATION_MATRIX)
    ca_inv = tril_inverse(ca)

    min_eig, gamma_max, g, feasible = nan, nan, 0.0, True
    ce_inv = ca_inv                               # E = A while gamma = 0 (the EKF)
    if cfg.hinf:
        if not np.all(np.isfinite(ca_inv)):
            return stopped(NON_FINITE, 0)
        min_eig, gamma_max = eq15_check(A, ca_inv, cfg.gamma, S_bar, cfg.s_scalar)   # (15)
        feasible = min_eig > 0.0
        prior_ok = (cfg.policy != GUARDED
                    or prior_allows(P_inv, cfg.gamma * (1.0 + 1.0 / GUARD), S_bar))
        g = eq15_policy(cfg.policy, feasible, prior_ok, cfg.gamma, gamma_max, cfg.margin)
        if g == STOP:
            return stopped(EQ15_FAILED, 0, min_eig, gamma_max, cfg.gamma, False)
        if g != 0.0:
            ce, ok = cholesky(A - g * S_bar)
            if not ok:
                return stopped(NOT_PD, EQ15_MATRIX, min_eig, gamma_max, g, feasible)
            ce_inv = tril_inverse(ce)
    PM_inv = spd_inverse_from_factor(ce_inv)                                   # P_k M_k^-1

    # (10); the a-posteriori rung's gain is P H^T (H P H^T + R)^-1 = A^-1 H^T R^-1
    K = gain(spd_inverse_from_factor(ca_inv) if cfg.posterior else PM_inv, HtRinv)
    x_next = predicted_state(at.fx, at.F, K, y_res, at.fH, Pbar, cfg.second)   # (11)
    Pbar_next, lam_next = Pbar, lam
    if cfg.second:
        M = np.eye(n) - g * S_bar @ P + HtRinv @ H_k @ P
        G = M if cfg.G_is_M else np.eye(n)
        lam_next, ok = multiplier(at.F, G, lam, HtRinv, y_res, cfg.xi)         # (13)
        if not ok:
            return stopped(NOT_PD, EQ13_MATRIX, min_eig, gamma_max, g, feasible)
        Pbar_next = quadratic_error(cfg.eta, Pbar, P, lam)                     # (14)
    P_next = predicted_matrix(at.F, PM_inv, Q)                                 # (12)

    if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(P_next))
            and np.all(np.isfinite(Pbar_next)) and np.all(np.isfinite(lam_next))):
        return stopped(NON_FINITE, 0, min_eig, gamma_max, g, feasible)
    y_full = np.full(m, nan)
    for a in range(q):
        y_full[rows[a]] = y_res[a]
    return Step(OK, 0, x_next, P_next, Pbar_next, lam_next, x + K @ y_res, PM_inv, y_full,
                min_eig, gamma_max, g, feasible, rejected)


#: The fields of a :func:`workspace`: the buffers of one step of the compiled engine, named
#: after the matrices of :func:`step`, with their shapes in the sizes ``n`` (states), ``m``
#: (measurements), ``kf`` and ``kh`` (the non-zeros of the Hessians of f and h).
WORKSPACE = (
    # the state x_k, P_k, Pbar_k, lam_k and the model's values at x_k (ModelAt's fields)
    ("x", "n"), ("P", "nn"), ("Pbar", "nn"), ("lam", "n"),
    ("fx", "n"), ("F", "nn"), ("fH", "nnn"), ("hx", "m"), ("H", "mn"), ("hH", "mnn"),
    # the weights: Q, the gap's Q_gap, the sub-step's Qj (substep_Q), R and Eq. 15's S_bar
    ("Q", "nn"), ("Q_gap", "nn"), ("Qj", "nn"), ("R", "mm"), ("S_bar", "nn"),
    # the measurements in use: y~, the innovation (m,), H and R of the rows, (H P) of them,
    # H P H^T + R and its factor, L^-1 y~, the second-order terms of h
    ("y_res", "m"), ("y_full", "m"), ("H_k", "mn"), ("R_k", "mm"), ("R_inv", "mm"),
    ("HP", "mn"), ("S", "mm"), ("z", "m"), ("tr_h", "m"),
    # Eqs. 10, 12, 15: factors, P^-1, A, E, P M^-1, H^T R^-1 and its product with y~
    ("L", "nn"), ("L_inv", "nn"), ("P_inv", "nn"), ("A", "nn"), ("A_factor_inv", "nn"),
    ("E", "nn"), ("PM_inv", "nn"), ("HtRinv", "nm"), ("HtRy", "n"),
    # Eqs. 10-12: K y~, the filtered and the next estimate, scratch, P_k+1, the terms of f
    ("Ky", "n"), ("x_post", "n"), ("x_next", "n"), ("T", "nn"), ("P_next", "nn"),
    ("tr_f", "n"),
    # Eqs. 13-14
    ("r", "m"), ("FFt", "nn"), ("rhs", "n"), ("lam_next", "n"), ("Pl", "n"),
    ("Pbar_next", "nn"),
    # Eq. 15's eigenvalue; scratch
    ("W", "nn"), ("d", "n"), ("c", "n"), ("w", "n"))
#: Its integer fields: the rows in use, the gate's memory (:func:`gate_memory`), the
#: Hessians' entries and their number (:func:`trace_terms_into`), the rows whose ``R_inv``
#: is held (a bit each; -1 none) and whether it had a factor, and whether the carried
#: ``Pbar`` and ``lam`` are finite (read where they carry over unchanged).
WORKSPACE_INT = (("rows", "m"), ("memory", "3m"), ("fH_entries", "f3"), ("hH_entries", "h3"),
                 ("fH_count", ""), ("hH_count", ""), ("R_rows", ""), ("R_ok", ""),
                 ("carried_finite", ""))


def workspace(n=None, m=None, fH_entries=None, hH_entries=None):
    """The buffers of the compiled step (:func:`step_into`) for ``n`` states and ``m``
    measurements (default :data:`N_X`, :data:`N_Y`), made once per record: a one-element
    structured array whose fields are :data:`WORKSPACE` (floats), :data:`WORKSPACE_INT` and
    ``rejected`` (m bytes, the gate's flags).

    One record, not an argument per buffer: compiled code passes it as one pointer, where
    a tuple of some 40 arrays was some 300 words copied at every call, and its fields'
    shapes are known when the step is compiled. ``fH_entries`` and ``hH_entries`` are the
    Hessians' structural non-zeros ``(i, j, k)`` (:func:`ehf.filters.fast.written_entries`;
    default every entry). The caller loads the state, the weights and
    ``carried_finite`` (:func:`load`).
    """
    n = N_X if n is None else int(n)
    m = N_Y if m is None else int(m)
    dense = lambda a: [(i, j, k) for i in range(a) for j in range(n) for k in range(n)]
    fe = np.array(dense(n) if fH_entries is None else fH_entries, dtype=np.int64).reshape(-1, 3)
    he = np.array(dense(m) if hH_entries is None else hH_entries, dtype=np.int64).reshape(-1, 3)
    sizes = {"n": (n,), "m": (m,), "3": (3,), "f": (max(1, len(fe)),), "h": (max(1, len(he)),)}
    shape = lambda spec: sum((sizes[c] for c in spec), ())
    dtype = np.dtype([(name, np.float64, shape(spec)) for name, spec in WORKSPACE]
                     + [(name, np.int64, shape(spec)) for name, spec in WORKSPACE_INT]
                     + [("rejected", np.uint8, (m,))], align=True)
    ws = np.zeros(1, dtype=dtype)
    w = ws[0]
    w["fH_entries"][:len(fe)] = fe
    w["hH_entries"][:len(he)] = he
    w["fH_count"], w["hH_count"] = len(fe), len(he)
    w["R_rows"] = -1
    return ws


def load(ws, x, P, Pbar, lam, Q=None, R=None, S_bar=None, Q_gap=None):
    """Put a state (and the weights given) into a :func:`workspace`, and whether the
    carried ``Pbar`` and ``lam`` are finite (what a first-order step checks of them)."""
    w = ws[0]
    for name, value in (("x", x), ("P", P), ("Pbar", Pbar), ("lam", lam), ("Q", Q), ("R", R),
                        ("S_bar", S_bar), ("Q_gap", Q_gap)):
        if value is not None:
            w[name] = value
    w["carried_finite"] = bool(np.all(np.isfinite(Pbar)) and np.all(np.isfinite(lam)))
    w["R_rows"] = -1                         # R_inv is made again for the new weights


@compiled()
def rows_R_inverse(ws, q):
    """``ws.R_inv = R_k^-1`` of the rows in use (:func:`step`'s ``R_inv``); False where
    ``R_k`` has no Cholesky factor. Made only where the rows differ from those it was last
    made for: ``ws.R`` is the same for a whole record, so the same rows give the same
    values, which the shipped records reuse at nearly every step."""
    m = N_Y
    key = 0
    if m < 62:
        for a in range(q):
            key |= 1 << ws.rows[a]
    else:
        key = -2                             # too many rows for a key: made every time
    if key != ws.R_rows or key == -2:
        ws.R_ok = factor_into(ws.R_k, q, ws.L)
        if ws.R_ok:
            invert_factor_into(ws.L, q, ws.L_inv, ws.R_inv)
        ws.R_rows = key
    return ws.R_ok != 0


@compiled()
def finite_step(ws, second):
    """Whether ``x_next``, ``P_next``, ``Pbar_next`` and ``lam_next`` are finite, as
    :func:`step` asks: one test without a branch per entry (where not ``second``, Pbar and
    lam carry over, and ``ws.carried_finite`` says whether they are finite)."""
    n = N_X
    ok = True
    for i in range(n):
        ok &= abs(ws.x_next[i]) < np.inf     # False for inf and NaN
        for j in range(n):
            ok &= abs(ws.P_next[i, j]) < np.inf
    if second:
        for i in range(n):
            ok &= abs(ws.lam_next[i]) < np.inf
            for j in range(n):
                ok &= abs(ws.Pbar_next[i, j]) < np.inf
    else:
        ok &= ws.carried_finite != 0
    return ok


@compiled(of=step)
def step_into(ws, y, cfg):
    """One step of Eqs. 10-15: :func:`step` on a :func:`workspace`.

    ``ws`` holds the state ``x, P, Pbar, lam``, the model's values at ``x`` (the fields of
    :class:`ModelAt`), the step's process weight ``Qj`` and ``R``, ``S_bar``; ``y`` is the
    measurement and ``cfg`` a record of :data:`CONFIG`. Returns ``(status, detail,
    min_eig, gamma_max, gamma_used, feasible)``. The rest of what :func:`step` returns is
    left in ``ws``: ``x_next``, ``P_next`` and, where ``second``, ``Pbar_next`` and
    ``lam_next`` (else Pbar and lam carry over unchanged), ``x_post``, ``PM_inv``,
    ``y_full`` and ``rejected``.
    """
    n, m = N_X, N_Y
    nan = np.nan
    hinf, second, gamma, s_scalar = cfg.hinf, cfg.second, cfg.gamma, cfg.s_scalar
    F, P, S_bar = ws.F, ws.P, ws.S_bar
    L, A, A_factor_inv, E, PM_inv, HtRinv = (ws.L, ws.A, ws.A_factor_inv, ws.E, ws.PM_inv,
                                             ws.HtRinv)
    kalman_gain = not hinf or cfg.posterior
    q = select_rows(ws, y, second, cfg.gate, kalman_gain)
    if not hinf:                                                               # the EKF
        if not positive_definite(P, L, ws.d):              # P's factor would be unused
            return NOT_PD, P_MATRIX, nan, nan, 0.0, False
        # H P H^T + R can lack a factor only where R does, P having one
        if not covariance_form(ws, q, True):
            return NOT_PD, R_MATRIX, nan, nan, 0.0, False
        min_eig, gamma_max, g, feasible = nan, nan, 0.0, True
    else:
        if q > 0 and not rows_R_inverse(ws, q):
            return NOT_PD, R_MATRIX, nan, nan, 0.0, False
        if not sweep_inverse_into(P, ws.P_inv, ws.w):
            return NOT_PD, P_MATRIX, nan, nan, 0.0, False
        information_into(ws.P_inv, ws.H_k, ws.R_inv, q, HtRinv, A)
        # A's factor is made only where it is used. With S_bar = s I, Eq. 15 needs none,
        # and where a g > 0 is used, the factor of E = A - g S_bar proves A positive
        # definite (A = E + g S_bar); only where it is not had is A factored, to use A^-1
        # or to report, as ehf.core.recursion.step does, which matrix has no factor.
        later = s_scalar > 0.0
        if not later:
            status = information_factor(A, L, A_factor_inv)
            if status != OK:
                return status, INFORMATION_MATRIX * (status == NOT_PD), nan, nan, 0.0, False
        min_eig, gamma_max = eq15_check_into(A, A_factor_inv, gamma, S_bar, s_scalar,
                                             ws.W, ws.T, ws.d, ws.c)             # (15)
        feasible = min_eig > 0.0
        prior_ok = (cfg.policy != GUARDED
                    or shifted_factor_exists(ws.P_inv, gamma * (1.0 + 1.0 / GUARD), S_bar, E))
        g = eq15_policy(cfg.policy, feasible, prior_ok, gamma, gamma_max, cfg.margin)
        if g == STOP:
            if later:
                status = information_inverse(A, PM_inv, ws.w)
                if status != OK:
                    return status, INFORMATION_MATRIX * (status == NOT_PD), nan, nan, 0.0, False
            return EQ15_FAILED, 0, min_eig, gamma_max, gamma, False
        if g > 0.0:
            for i in range(n):
                for j in range(n):
                    E[i, j] = A[i, j] - g * S_bar[i, j]
        if g > 0.0 and sweep_inverse_into(E, PM_inv, ws.w):                  # P_k M_k^-1
            pass
        elif later:         # E = A where g = 0; A's verdict where E has no inverse
            status = information_inverse(A, PM_inv, ws.w)
            if status != OK:
                return status, INFORMATION_MATRIX * (status == NOT_PD), nan, nan, 0.0, False
            if g != 0.0:
                return NOT_PD, EQ15_MATRIX, min_eig, gamma_max, g, feasible
        else:
            if g != 0.0:
                return NOT_PD, EQ15_MATRIX, min_eig, gamma_max, g, feasible
            spd_inverse_into(A_factor_inv, n, PM_inv)                         # E = A
        if cfg.posterior:   # (10) a-posteriori: K = P H^T (H P H^T + R)^-1, as the EKF's
            if not covariance_form(ws, q, False):
                return NOT_PD, R_MATRIX, min_eig, gamma_max, g, feasible
        else:               # (10) K y~ = P M^-1 (H^T R^-1 y~)
            for i in range(n):
                v = 0.0
                for b in range(q):
                    v += HtRinv[i, b] * ws.y_res[b]
                ws.HtRy[i] = v
            matrix_vector(PM_inv, ws.HtRy, ws.Ky)
    predicted_state_into(ws, second)                                          # (11)
    if second:
        matrix_vector(P, ws.lam, ws.Pl)                         # P_k lam_k: (13) and (14)
        if not multiplier_into(ws, F, ws.lam, g, S_bar, cfg.G_is_M, cfg.xi, q):     # (13)
            return NOT_PD, EQ13_MATRIX, min_eig, gamma_max, g, feasible
        quadratic_error_into(cfg.eta, ws.Pbar, ws.Pl, ws.Pbar_next)                # (14)
    predicted_matrix_into(F, PM_inv, ws.Qj, ws.T, ws.P_next)                       # (12)
    if not finite_step(ws, second):
        return NON_FINITE, 0, min_eig, gamma_max, g, feasible
    for r in range(m):
        ws.y_full[r] = nan
    for a in range(q):
        ws.y_full[ws.rows[a]] = ws.y_res[a]
    return OK, 0, min_eig, gamma_max, g, feasible


def gap_weight(i, gap_q, Q_gap):
    """Sub-step i's share of a bridged gap's process weight, ``(2i + 1) gap_q Q_gap``
    (:func:`step_plan`): sub-step i of a step uses ``q_scale Q + gap_weight(i, ...)``.
    Compiled twin: :func:`ehf.core.kernel.substep_Q`."""
    return (2 * i + 1) * gap_q * Q_gap


@compiled(of=gap_weight)
def substep_Q(Qj, QS_j, Q, i, GQ_j, Q_gap):
    """Twin of the sub-step weight ``QS_j Q + recursion.gap_weight(i, GQ_j, Q_gap)``, into
    ``Qj`` (:func:`gap_weight`, :func:`step_plan`)."""
    n = Q.shape[0]
    for a in range(n):
        for b in range(n):
            Qj[a, b] = QS_j * Q[a, b] + (2 * i + 1) * GQ_j * Q_gap[a, b]


#: A measurement row the gate rejects this many times in a row (present samples; 5 s at
#: 2 Hz) after it had fitted for :data:`FITTED` samples in a row has locked the filter
#: out: its P no longer covers its error (one corrupted gyro sample turned the attitude by
#: 2.5 deg, against a 3 sqrt(P) of 0.1 deg, and the gate then refused every later IRES
#: sample). :func:`recover_from_lockout` widens P until the measurements fit again.
LOCKOUT = 10
#: A row counts as having fitted when the gate kept this many of its samples in a row
#: before the rejections began. It tells a transient fault from a model that is wrong
#: there: on the shipped scenarios where the small-angle model is strained (a 30 deg yaw, a
#: 40 deg slew) the long runs of rejections begin within two samples of the row's start or
#: of its last rejection, never after a fitted stretch, and P is left alone there.
FITTED = 100
#: How much P widens at each step of a lock-out: 4 (its standard deviations 2x), so that a
#: 25-sigma error fits the gate again within a few steps.
INFLATION = 4.0
#: At most this many widenings a lock-out (standard deviations 2^8 = 256x, enough for an
#: error of degrees): where the row still does not fit, widening on would only take P to
#: overflow; the gate then goes on refusing the row.
MAX_WIDENINGS = 8


def gate_memory(m):
    """What :func:`recover_from_lockout` remembers of each of ``m`` rows between steps,
    zero at the start: its rejections in a row, the samples it fitted in a row, and how
    many it had fitted before the current rejections began ((3, m) integers)."""
    return np.zeros((3, m), dtype=np.int64)


def recover_from_lockout(P, memory, y, rejected):
    """After a step with measurement ``y``: count each present row's rejections and fits
    in a row in ``memory`` (:func:`gate_memory`; a missing sample leaves them), and where a
    row that had fitted :data:`FITTED` times in a row has now been rejected
    :data:`LOCKOUT` times in a row, widen the next ``P`` in place by :data:`INFLATION`,
    until that row fits the gate again (at most :data:`MAX_WIDENINGS` times in a row). Every
    filter and engine calls it after each step that had a measurement. Returns whether
    ``P`` was widened (:attr:`RunResult.widened`)."""
    locked = False
    for r in range(y.size):
        if np.isnan(y[r]):
            continue
        if rejected[r]:
            if memory[0, r] == 0:
                memory[2, r] = memory[1, r]          # the fit before these rejections
            memory[0, r] += 1
            memory[1, r] = 0
            if (memory[2, r] >= FITTED
                    and LOCKOUT <= memory[0, r] < LOCKOUT + MAX_WIDENINGS):
                locked = True
        else:
            memory[0, r] = 0
            memory[1, r] += 1
    if locked:
        n = P.shape[0]
        for a in range(n):
            for b in range(n):
                P[a, b] *= INFLATION
    return locked


#: The functions of this module that compiled code may call (ehf.filters.fast registers them for the
#: compiled UKF and MEKF; the compiled EKF, EHF and SOEHF run ehf.core.kernel).
KERNELS = (cholesky, tril_inverse, spd_inverse_from_factor, trace_terms, available_rows,
           residual, gate_rejects, gated, innovation_gate, information, eq15_check,
           eq15_policy, prior_allows, gain, predicted_state, predicted_matrix, multiplier,
           quadratic_error, gap_weight, gate_memory, recover_from_lockout)


# ----------------------------------------------------------------------------- validation

def finite_array(a, name):
    """``a`` as a float array, or a ValueError naming it."""
    try:
        a = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric: {exc}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite entries: {a}")
    return a


def measurement(y, m, k):
    """Step ``k``'s measurement as an (m,) float array, NaN where missing, or a ValueError
    (the check of every Python-driven step)."""
    y = np.asarray(y, dtype=float)
    if y.shape != (m,):
        raise ValueError(f"step {k}: y must have shape ({m},), got {y.shape}")
    if np.any(np.isinf(y)):
        raise ValueError(f"step {k}: y has infinite entries: {y}")
    return y


def finite_scalar(a, name):
    """``a`` as a finite float, or a ValueError naming it."""
    a = finite_array(a, name)
    if a.ndim != 0:
        raise ValueError(f"{name} must be a number, got shape {a.shape}")
    return float(a)


def symmetric(a, n, name, definite=True):
    """``a`` as an (n, n) symmetric positive (semi)definite float array, or a ValueError."""
    a = finite_array(a, name)
    if a.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {a.shape}")
    if not np.allclose(a, a.T, rtol=1e-10, atol=1e-14 * max(1.0, np.abs(a).max())):
        raise ValueError(f"{name} must be symmetric")
    smallest = np.linalg.eigvalsh(a).min()
    if definite and smallest <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {smallest:.3g})")
    if not definite and smallest < -1e-12 * max(1.0, np.abs(a).max()):
        raise ValueError(f"{name} must be positive semidefinite "
                         f"(smallest eigenvalue {smallest:.3g})")
    return a


def record_inputs(parameters, ys, f_args, h_args, q_scale, substeps, gap_q, Q_gap):
    """A record's inputs to a Python-driven run, checked: the measurements (N, m), the
    per-step model arguments (lists of N tuples, default empty) and the step plan
    (:func:`step_plan`). Returns ``(ys, f_args, h_args, q_scale, substeps, gap_q, Q_gap)``.
    """
    ys = np.asarray(ys, dtype=float)
    if ys.ndim != 2 or ys.shape[1] != parameters.m:
        raise ValueError(f"ys must have shape (N, {parameters.m}), got {ys.shape}")
    N = ys.shape[0]
    f_args = [()] * N if f_args is None else list(f_args)
    h_args = [()] * N if h_args is None else list(h_args)
    if len(f_args) != N or len(h_args) != N:
        raise ValueError(f"f_args and h_args need one entry per step ({N}), "
                         f"got {len(f_args)} and {len(h_args)}")
    for name, seq in (("f_args", f_args), ("h_args", h_args)):
        for k, args in enumerate(seq):
            for a in args:
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"{name}[{k}] has non-finite entries: {args}")
    plan = step_plan(q_scale, substeps, N, gap_q, Q_gap, parameters.n)
    return (ys, f_args, h_args) + plan


def step_plan(q_scale, substeps, N, gap_q=None, Q_gap=None, n=None):
    """How each of N steps propagates, checked: ``(q_scale, substeps, gap_q, Q_gap)``.

    Step k propagates in ``substeps[k]`` sub-steps (int >= 1, default 1); sub-step i uses
    the process weight ``q_scale[k] Q + (2i + 1) gap_q[k] Q_gap`` (``q_scale`` default 1,
    ``gap_q`` default 0). Summed over a bridged gap of n sub-steps the second term is
    ``n^2 gap_q[k] Q_gap``: with ``gap_q = dt^2`` and ``Q_gap`` the variance of the rate
    error, the error of an unknown rate held over the gap's length, which grows with the
    gap, not with its square root. ``Q_gap`` is (n, n), positive semidefinite (default 0).
    """
    qs = np.ones(N) if q_scale is None else np.ascontiguousarray(q_scale, dtype=float)
    ns = np.ones(N, dtype=np.int64) if substeps is None else np.asarray(substeps)
    gq = np.zeros(N) if gap_q is None else np.ascontiguousarray(gap_q, dtype=float)
    if qs.shape != (N,) or ns.shape != (N,) or gq.shape != (N,):
        raise ValueError(f"q_scale, substeps and gap_q need one entry per step ({N}), got "
                         f"shapes {qs.shape}, {ns.shape} and {gq.shape}")
    for name, a in (("q_scale", qs), ("gap_q", gq)):
        if not (np.all(np.isfinite(a)) and np.all(a >= 0)):
            raise ValueError(f"{name} must be finite and >= 0")
    if not (np.issubdtype(ns.dtype, np.integer) and np.all(ns >= 1)):
        raise ValueError("substeps must be integers >= 1")
    if n is None:
        n = 0 if Q_gap is None else np.shape(Q_gap)[0]
    Qg = np.zeros((n, n)) if Q_gap is None else symmetric(Q_gap, n, "Q_gap", definite=False)
    return qs, np.ascontiguousarray(ns, dtype=np.int64), gq, np.ascontiguousarray(Qg)


def check_gate(gate):
    """The innovation gate as a float > 0 (``inf`` = off), or a ValueError."""
    try:
        g = float(gate)
    except (TypeError, ValueError):
        raise ValueError(f"gate must be a number of standard deviations > 0 or inf (off), "
                         f"got {gate!r}") from None
    if not g > 0:
        raise ValueError(f"gate must be > 0 standard deviations (inf turns it off), got {g}")
    return g


def choice(value, allowed, name):
    """``value`` if it is one of ``allowed``, else a ValueError listing them."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return value


#: The layout of a filter's scalar parameters as the steps of both engines read them
#: (:attr:`Parameters.config`): one record, its fields named as in :class:`Parameters`
#: (the policy by its index in :data:`POLICIES`, ``G_is_M`` for ``G == "M"``).
CONFIG = np.dtype([("hinf", np.bool_), ("second", np.bool_), ("posterior", np.bool_),
                   ("gamma", np.float64),
                   ("s_scalar", np.float64), ("policy", np.int64), ("margin", np.float64),
                   ("G_is_M", np.bool_), ("eta", np.float64), ("xi", np.float64),
                   ("gate", np.float64)])


def _frozen(a):
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Parameters:
    """The validated, fixed parameters of one filter (the state is a :class:`State`).

    Parameters
    ----------
    Q, R : array_like
        Process weight (n, n), positive semidefinite, and measurement weight (m, m),
        positive definite.
    hinf, second, posterior : bool
        The rung: EKF (all False), EHF (``hinf``), SOEHF (``hinf, second``), the
        a-posteriori EHF (``hinf, posterior``).
    gamma : float
        Performance parameter of Eqs. 6 and 15, ``>= 0`` (ignored by the EKF). Its scale
        is the inverse square of the state's units (Eq. 15 compares ``gamma S_bar`` with
        ``P^-1``).
    S_bar : array_like, optional
        Error weight ``L^T S L`` of Eq. 15 (n, n), positive semidefinite; default identity.
    infeasible : {"bound", "raise", "ekf", "guard"}
        Eq. 15 policy (:data:`POLICIES`).
    margin : float
        Fraction of the step's ``gamma_max`` used by ``"bound"``, ``0 < margin < 1``.
    G : {"M", "I"}
        ``G_k`` of Eq. 13.
    eta, xi : float
        Forgetting factor of Eq. 14 (``0 < eta <= 1``), regularisation of Eq. 13 (``> 0``).
    gate : float
        Innovation gate in predicted standard deviations (default :data:`GATE`); ``inf``
        turns it off.
    """

    Q: np.ndarray
    R: np.ndarray
    hinf: bool = False
    second: bool = False
    posterior: bool = False
    gamma: float = 0.0
    S_bar: np.ndarray | None = None
    infeasible: str = POLICIES[0]
    margin: float = DEFAULT_MARGIN
    G: str = G_CHOICES[0]
    eta: float = PAPER_ETA
    xi: float = PAPER_XI
    gate: float = GATE
    s_scalar: float = field(init=False, default=0.0)

    def __post_init__(self):
        Q = finite_array(self.Q, "Q")
        if Q.ndim != 2 or Q.shape[0] != Q.shape[1]:
            raise ValueError(f"Q must be a square matrix, got shape {Q.shape}")
        n = Q.shape[0]
        R = finite_array(self.R, "R")
        if R.ndim != 2 or R.shape[0] != R.shape[1]:
            raise ValueError(f"R must be a square matrix, got shape {R.shape}")
        S_bar = np.eye(n) if self.S_bar is None else symmetric(self.S_bar, n, "S_bar", False)
        gamma = finite_scalar(self.gamma, "gamma")
        if gamma < 0:
            raise ValueError(f"gamma must be >= 0, got {gamma}")
        if (self.second or self.posterior) and not self.hinf:
            raise ValueError("the second-order and the a-posteriori filters are H-infinity "
                             "filters: second and posterior need hinf")
        if self.second and self.posterior:
            raise ValueError("the a-posteriori rung is first order: posterior excludes second")
        eta, xi, margin = (finite_scalar(self.eta, "eta"), finite_scalar(self.xi, "xi"),
                           finite_scalar(self.margin, "margin"))
        if not 0 < eta <= 1:
            raise ValueError(f"eta must satisfy 0 < eta <= 1, got {eta}")
        if xi <= 0:
            raise ValueError(f"xi must be > 0, got {xi}")
        if not 0 < margin < 1:
            raise ValueError(f"margin must satisfy 0 < margin < 1, got {margin}")
        gate = check_gate(self.gate)
        d = S_bar[0, 0]
        s_scalar = float(d) if d > 0 and np.array_equal(S_bar, d * np.eye(n)) else 0.0
        values = dict(Q=_frozen(symmetric(Q, n, "Q", definite=False)),
                      R=_frozen(symmetric(R, R.shape[0], "R")), hinf=bool(self.hinf),
                      second=bool(self.second), posterior=bool(self.posterior),
                      gamma=gamma if self.hinf else 0.0,
                      S_bar=_frozen(S_bar), infeasible=choice(self.infeasible, POLICIES,
                                                              "infeasible"),
                      margin=margin, G=choice(self.G, G_CHOICES, "G"), eta=eta, xi=xi,
                      gate=gate, s_scalar=s_scalar)
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @functools.cached_property
    def config(self):
        """The scalar parameters as both engines' steps take them: a one-row, read-only
        record array of :data:`CONFIG` (``config[0]`` is the ``cfg`` of :func:`step`)."""
        values = dict(hinf=self.hinf, second=self.second, posterior=self.posterior,
                      gamma=self.gamma,
                      s_scalar=self.s_scalar, policy=self.policy_code, margin=self.margin,
                      G_is_M=self.G == "M", eta=self.eta, xi=self.xi, gate=self.gate)
        assert tuple(values) == CONFIG.names, "Parameters.config and CONFIG disagree"
        out = np.zeros(1, dtype=CONFIG).view(np.recarray)
        for name, value in values.items():
            out[name] = value
        out.flags.writeable = False
        return out

    @property
    def policy_code(self):
        """The index of :attr:`infeasible` in :data:`POLICIES`, as the kernels take it."""
        return POLICIES.index(self.infeasible)

    @property
    def n(self):
        """Number of states."""
        return self.Q.shape[0]

    @property
    def m(self):
        """Number of measurements."""
        return self.R.shape[0]

    def check_kalman(self, name):
        """A ValueError unless these are a Kalman filter's parameters (``hinf=False``), as
        the UKF and the MEKF take them; ``name`` is the filter's."""
        if self.hinf:
            raise ValueError(f"the {name} is a Kalman filter: parameters must be those of an "
                             f"EKF (hinf=False)")

    def check_model(self, n, m):
        """A ValueError unless the model has ``n`` states and ``m`` measurements like Q and R."""
        if (self.n, self.m) != (n, m):
            raise ValueError(f"the model has {n} states and {m} measurements, but Q is "
                             f"{self.Q.shape} and R is {self.R.shape}; they must be ({n}, {n}) "
                             f"and ({m}, {m})")


@dataclass(frozen=True)
class State:
    """The state of a filter between steps: ``x_k, P_k, Pbar_k, lam_k`` and the index k.

    Use :meth:`initial` to make a checked one from the initial values.
    """

    x: np.ndarray
    P: np.ndarray
    Pbar: np.ndarray
    lam: np.ndarray
    k: int = 0

    @classmethod
    def initial(cls, x0, P0, lambda0=PAPER_LAMBDA0, Pbar0=None):
        """Checked initial state.

        Parameters
        ----------
        x0 : array_like, (n,)
            Initial estimate.
        P0 : array_like, (n, n)
            Initial matrix, symmetric positive definite.
        lambda0 : float or array_like, (n,)
            Initial Lagrange multiplier of Eq. 13 (used by the SOEHF only).
        Pbar0 : array_like, (n, n), optional
            Initial matrix of Eq. 14, positive semidefinite (default 0).
        """
        x = finite_array(x0, "x0")
        if x.ndim != 1:
            raise ValueError(f"x0 must be a 1-D array, got shape {x.shape}")
        n = x.size
        lam = finite_array(lambda0, "lambda0")
        lam = np.full(n, float(lam)) if lam.ndim == 0 else lam
        if lam.shape != (n,):
            raise ValueError(f"lambda0 must be a scalar or have shape ({n},), got "
                             f"{np.shape(lambda0)}")
        Pbar = np.zeros((n, n)) if Pbar0 is None else symmetric(Pbar0, n, "Pbar0", False)
        return cls(x=_frozen(x), P=_frozen(symmetric(P0, n, "P0")), Pbar=_frozen(Pbar),
                   lam=_frozen(lam))

    def check(self, parameters):
        """A ValueError unless this state has the parameters' number of states."""
        if self.x.size != parameters.n:
            raise ValueError(f"x0 has {self.x.size} states but Q is {parameters.Q.shape}")


class HoldsState:
    """The filter classes' view of the :class:`State` they hold as ``self.state``: the
    predicted ``x``, ``P`` and the step count ``k`` (read only)."""

    @property
    def x(self):
        return self.state.x

    @property
    def P(self):
        return self.state.P

    @property
    def k(self):
        return self.state.k
