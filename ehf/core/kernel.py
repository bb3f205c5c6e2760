"""The compiled twins of Eqs. 10-15: the step of :mod:`ehf.core.recursion` written for the
machine, at the sizes it is compiled for (:data:`N_X`, :data:`N_Y`).

:mod:`ehf.core.recursion` states the step in numpy: it is what the reference engine runs and
what the notebooks show. Compiled as it stands, that form allocates a small array for
nearly every product and hands each ``@`` to BLAS, whose call costs more than a 6x6
product: about 5 us per EKF step here. Below, the same equations run as loops, into
buffers made once per record (:func:`workspace`).

Each function names the function of :mod:`ehf.core.recursion` it computes, and the equation.
``tests/test_twins.py`` holds each equal to that function on random inputs,
``tests/test_kernel.py`` whole steps, and
``tests/test_fast.py`` holds whole runs equal to the reference engine. Some things are
computed another way, to the same values (to rounding):

* Eq. 15's smallest eigenvalue, which :func:`smallest_eigenvalue` finds without solving an
  eigenvalue problem (LAPACK's call through numba costs more than the rest of the step);
* the EKF's ``P M^-1`` and ``K`` (gamma = 0), by the matrix inversion lemma
  (:func:`covariance_form`): one q x q factor instead of two 6 x 6 ones;
* Eq. 13's ``M_k lam_k`` from products with vectors (:func:`multiplier`), never forming
  ``M_k``;
* the H-infinity rungs factor ``A_k`` only where the factor is used or a failure must be
  named (:func:`step`).

Everything here is compiled by :mod:`ehf.filters.fast` (``register_jitable``); it is not meant to
be called from Python.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba.extending import overload, register_jitable

from ehf.core import recursion

from ehf.core.recursion import (EQ13_MATRIX, EQ15_FAILED, EQ15_MATRIX, GUARD, GUARDED,
                        INFORMATION_MATRIX, NON_FINITE, NOT_PD, OK, P_MATRIX, R_MATRIX, STOP,
                        eq15_policy, gate_rejects)

#: How the step's functions are compiled: without numba's reference counting (``_nrt=False``).
#: They only index buffers made by :func:`workspace` and the caller, so they need none, and
#: the counting cost more than the arithmetic: an atomic increment and decrement for every
#: array a function touches, half of an EKF step here (1.7 us with it, 0.85 us without).
#: Such a function must not return an array to a caller that counts references (that
#: caller would release a reference it was never given); none here returns one.
jitable = register_jitable(nogil=True, _nrt=False)

# The functions of ehf.core.recursion that compiled code calls (the policy and gate rules here;
# the compiled UKF and MEKF call more) are registered once, here: compiled as they stand,
# except the Cholesky factor and triangular inverse, whose LAPACK calls through numba cost
# more than the loops at this size.

@overload(recursion.cholesky, jit_options={"nogil": True})
def _cholesky_loops(a):
    """Compiled :func:`ehf.core.recursion.cholesky`: :func:`ehf.core.recursion.cholesky_by_loops`."""
    return recursion.cholesky_by_loops


@overload(recursion.tril_inverse, jit_options={"nogil": True})
def _tril_inverse_loops(L):
    """Compiled :func:`ehf.core.recursion.tril_inverse`: :func:`ehf.core.recursion.tril_inverse_by_loops`."""
    return recursion.tril_inverse_by_loops


for _fn in recursion.KERNELS:
    if _fn not in (recursion.cholesky, recursion.tril_inverse):
        register_jitable(nogil=True)(_fn)

#: The sizes the loops are compiled for: the CBERS-2 model's 6 states and 4 measurements,
#: which the compiled engine checks (:func:`ehf.filters.fast.run`). Loops over sizes known
#: when compiled ran 20-25 % faster per step than the same loops over the arrays' sizes
#: (measured on the shipped record, interleaved runs); a model of other sizes runs on the
#: reference engine until the kernel is compiled per model.
N_X, N_Y = 6, 4

#: Laguerre iterations :func:`smallest_eigenvalue` makes before it asks LAPACK (3 to 5 do
#: on the shipped records).
EIG_MOST = 20

#: The buffers of one step, made once per record by :func:`workspace`; the names are the
#: matrices of ``ehf.core.recursion.step``.
Workspace = namedtuple("Workspace", [
    "rows", "y_res", "y_full", "rejected",            # measurements present, y~, gate
    "H_k", "R_k", "R_inv", "L", "L_inv",              # rows of H and R in use; factors
    "P_inv", "A", "A_factor_inv", "E", "PM_inv",            # Eqs. 10, 12, 15
    "HtRinv", "K", "Ky", "x_post", "x_next", "T", "P_next",  # Eqs. 10-12
    "r", "FFt", "rhs", "lam_next", "Pl", "Pbar_next",        # Eqs. 13-14
    "W", "d", "c", "w",                              # Eq. 15's eigenvalue; scratch
    "A_inv"])                                        # the a-posteriori gain's A^-1


@register_jitable(nogil=True, _nrt=True)  # allocates: with reference counting
def workspace():
    """The buffers of :func:`step`, at the kernel's sizes :data:`N_X` and :data:`N_Y`."""
    n, m = N_X, N_Y
    return Workspace(
        rows=np.empty(m, np.int64), y_res=np.empty(m), y_full=np.empty(m),
        rejected=np.zeros(m, np.bool_), H_k=np.zeros((m, n)), R_k=np.zeros((m, m)),
        R_inv=np.zeros((m, m)), L=np.zeros((n, n)), L_inv=np.zeros((n, n)),
        P_inv=np.zeros((n, n)), A=np.zeros((n, n)), A_factor_inv=np.zeros((n, n)),
        E=np.zeros((n, n)), PM_inv=np.zeros((n, n)), HtRinv=np.zeros((n, m)),
        K=np.zeros((n, m)), Ky=np.zeros(n), x_post=np.zeros(n), x_next=np.zeros(n),
        T=np.zeros((n, n)), P_next=np.zeros((n, n)), r=np.zeros(m), FFt=np.zeros((n, n)),
        rhs=np.zeros(n), lam_next=np.zeros(n), Pl=np.zeros(n), Pbar_next=np.zeros((n, n)),
        W=np.zeros((n, n)), d=np.zeros(n), c=np.zeros(n), w=np.zeros(n),
        A_inv=np.zeros((n, n)))


# ----------------------------------------------------------------------------- linear algebra

@jitable
def factor(a, k, L):
    """Lower Cholesky factor of ``a[:k, :k]`` into ``L[:k, :k]`` (zeros above the diagonal);
    whether ``a`` is positive definite. :func:`ehf.core.recursion.cholesky_by_loops`.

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


@jitable
def tril_inverse(L, k, L_inv):
    """``L_inv = L^-1`` of the lower-triangular ``L[:k, :k]``, by forward substitution.
    :func:`ehf.core.recursion.tril_inverse_by_loops`."""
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


@jitable
def spd_inverse_from_factor(L_inv, k, out):
    """``out = L^-T L^-1``: the inverse of ``L L^T`` from ``L_inv = L^-1`` (leading ``k x k``).
    :func:`ehf.core.recursion.spd_inverse_from_factor`."""
    for i in range(k):
        for j in range(i, k):
            v = 0.0
            for q in range(j, k):
                v += L_inv[q, i] * L_inv[q, j]
            out[i, j] = v
            out[j, i] = v


@jitable
def invert_factor(L, k, L_inv, out):
    """``out = (L L^T)^-1``, with ``L_inv = L^-1`` on the way (leading ``k x k`` blocks)."""
    tril_inverse(L, k, L_inv)
    spd_inverse_from_factor(L_inv, k, out)


@jitable
def solve_factor(L, b, z, out):
    """``out = (L L^T)^-1 b`` by forward and back substitution (``z`` scratch; n x n)."""
    n = N_X
    for i in range(n):
        v = b[i]
        for j in range(i):
            v -= L[i, j] * z[j]
        z[i] = v / L[i, i]
    for i in range(n - 1, -1, -1):
        v = z[i]
        for j in range(i + 1, n):
            v -= L[j, i] * out[j]
        out[i] = v / L[i, i]


@jitable
def finite_vector(a):
    """Whether every entry of the vector ``a`` is finite."""
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    return True


@jitable
def finite_matrix(a):
    """Whether every entry of the matrix ``a`` is finite."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not np.isfinite(a[i, j]):
                return False
    return True


@jitable
def shifted_factor_exists(a, shift, S_bar, L):
    """Whether ``a - shift S_bar`` is positive definite; its factor is left in ``L``.
    With ``a = P^-1``: :func:`ehf.core.recursion.prior_allows`."""
    n = N_X
    for i in range(n):
        for j in range(n):
            L[i, j] = a[i, j] - shift * S_bar[i, j]
    return factor(L, n, L)


@jitable
def trace_term(hessian, Pbar):
    """``tr[hessian Pbar]``: one second-order term of Eq. 11 (:func:`ehf.core.recursion.trace_terms`)."""
    n = N_X
    v = 0.0
    for i in range(n):
        for j in range(n):
            v += hessian[i, j] * Pbar[j, i]
    return v


@jitable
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


@jitable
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


@register_jitable(nogil=True, _nrt=True)  # LAPACK allocates: with reference counting
def lapack_smallest(A):
    """``lambda_min`` of the symmetric ``A`` by LAPACK: :func:`smallest_eigenvalue`'s fallback."""
    return np.linalg.eigvalsh(A)[0]


# ----------------------------------------------------------------------------- the step

@jitable
def select_rows(ws, y, at, R, P, Pbar, second, gate):
    """The rows in use: present (not NaN) and passed by the gate, into ``ws.rows``; their
    residual ``y~`` (Eq. 11, with the second-order term when ``second``) into ``ws.y_res``,
    the gate's flags into ``ws.rejected``, and ``ws.H_k``, ``ws.R_k``. Returns their number
    q. :func:`ehf.core.recursion.available_rows`, :func:`~ehf.core.recursion.residual` and
    :func:`~ehf.core.recursion.innovation_gate`."""
    n, m = N_X, N_Y
    hx, H, hH = at.hx, at.H, at.hH
    rows, y_res, rejected, H_k, R_k = ws.rows, ws.y_res, ws.rejected, ws.H_k, ws.R_k
    q = 0
    for r in range(m):
        rejected[r] = False
        if np.isnan(y[r]):
            continue
        res = y[r] - hx[r]
        if second:
            res -= 0.5 * trace_term(hH[r], Pbar)
        if gate < np.inf:
            spread = R[r, r]
            for i in range(n):
                Ph = 0.0
                for j in range(n):
                    Ph += P[i, j] * H[r, j]
                spread += H[r, i] * Ph
            if gate_rejects(res, spread, gate):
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


@jitable
def information(P_inv, H_k, R_inv, q, HtRinv, A):
    """``A_k = P_k^-1 + H_k^T R^-1 H_k`` and ``H_k^T R^-1`` (Eqs. 10, 12 and 15).
    :func:`ehf.core.recursion.information`."""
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


@jitable
def covariance_form(P, q, H_k, R_k, T, S, L, L_inv, S_inv, K, PM_inv):
    """The EKF's ``P M^-1 = (P^-1 + H^T R^-1 H)^-1`` and ``K = P M^-1 H^T R^-1`` (Eqs. 10,
    12 at gamma = 0) by the matrix inversion lemma: ``K = P H^T (H P H^T + R)^-1`` and
    ``P M^-1 = P - K H P``, one q x q factor instead of two 6 x 6 ones. False where
    ``H P H^T + R`` has no Cholesky factor. The EKF rung of :func:`ehf.core.recursion.step`."""
    n = N_X
    for a in range(q):                       # T = H P (q x n)
        for j in range(n):
            v = 0.0
            for c in range(n):
                v += H_k[a, c] * P[c, j]
            T[a, j] = v
    for a in range(q):                       # S = H P H^T + R
        for b in range(a, q):
            v = R_k[a, b]
            for c in range(n):
                v += T[a, c] * H_k[b, c]
            S[a, b] = v
            S[b, a] = v
    if q > 0:
        if not factor(S, q, L):
            return False
        invert_factor(L, q, L_inv, S_inv)
    for i in range(n):                       # K = (H P)^T S^-1
        for b in range(q):
            v = 0.0
            for a in range(q):
                v += T[a, i] * S_inv[a, b]
            K[i, b] = v
    for i in range(n):                       # P M^-1 = P - K H P
        for j in range(i, n):
            v = P[i, j]
            for a in range(q):
                v -= K[i, a] * T[a, j]
            PM_inv[i, j] = v
            PM_inv[j, i] = v
    return True


@jitable
def information_factor(A, L, A_factor_inv):
    """``A_factor_inv = L^-1`` of ``A = L L^T``: OK, NOT_PD (no factor; detail 1) or
    NON_FINITE (the inverse overflowed; detail 0), the checks of :func:`ehf.core.recursion.step`."""
    if not factor(A, N_X, L):
        return NOT_PD
    tril_inverse(L, N_X, A_factor_inv)
    if not finite_matrix(A_factor_inv):
        return NON_FINITE
    return OK


@jitable
def eq15_check(A, A_factor_inv, gamma, S_bar, s_scalar, W, T, d, c):
    """Eq. 15: smallest eigenvalue of ``A - gamma S_bar`` and the largest feasible gamma,
    by :func:`smallest_eigenvalue`. :func:`ehf.core.recursion.eq15_check`."""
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


@jitable
def predicted_state(x, fx, F, fH, Pbar, K, y_res, q, second, Ky, x_post, x_next):
    """Eq. 11, ``x_k+1 = f(x_k) + 1/2 sum_i e_i tr[d2f_i/dx2 Pbar_k] + F_k K_k y~_k``, and the
    filtered ``x_k + K_k y~_k``. :func:`ehf.core.recursion.predicted_state`."""
    n = N_X
    for i in range(n):
        v = 0.0
        for b in range(q):
            v += K[i, b] * y_res[b]
        Ky[i] = v
        x_post[i] = x[i] + v
    for i in range(n):
        v = 0.0
        for j in range(n):
            v += F[i, j] * Ky[j]
        x_next[i] = fx[i] + v
    if second:
        for i in range(n):
            x_next[i] += 0.5 * trace_term(fH[i], Pbar)


@jitable
def predicted_matrix(F, PM_inv, Q, T, P_next):
    """Eq. 12: ``P_k+1 = F_k P_k M_k^-1 F_k^T + Q``, symmetric by construction.
    :func:`ehf.core.recursion.predicted_matrix`."""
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


@jitable
def matrix_vector(M, v, out):
    """``out = M v`` for an n x n ``M``."""
    n = N_X
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * v[j]
        out[i] = s


@jitable
def substep_Q(Qj, QS_j, Q, i, GQ_j, Q_gap):
    """Twin of the sub-step weight ``QS_j Q + recursion.gap_weight(i, GQ_j, Q_gap)``, into
    ``Qj`` (:func:`ehf.core.recursion.gap_weight`, :func:`ehf.core.recursion.step_plan`)."""
    n = Q.shape[0]
    for a in range(n):
        for b in range(n):
            Qj[a, b] = QS_j * Q[a, b] + (2 * i + 1) * GQ_j * Q_gap[a, b]


@jitable
def multiplier(ws, F, lam, g, S_bar, G_is_M, xi, q):
    """Eq. 13: ``lam_k+1 = (F F^T + xi I)^-1 F (G_k lam_k - H_k^T R^-1 y~_k)``, with
    ``G_k = M_k = I - g S_bar P + H^T R^-1 H P`` or I; False where ``F F^T + xi I`` has no
    Cholesky factor. :func:`ehf.core.recursion.multiplier`.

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
    if not factor(FFt, n, L):
        return False
    solve_factor(L, rhs, w, lam_next)
    return True


@jitable
def quadratic_error(eta, Pbar, Pl, Pbar_next):
    """Eq. 14: ``Pbar_k+1 = eta Pbar_k + (1 - eta) P_k lam_k lam_k^T P_k``, given
    ``Pl = P_k lam_k``. :func:`ehf.core.recursion.quadratic_error`."""
    n = N_X
    for i in range(n):
        for j in range(n):
            Pbar_next[i, j] = eta * Pbar[i, j] + (1.0 - eta) * (Pl[i] * Pl[j])


@jitable
def step(ws, x, P, Pbar, lam, y, at, Q, R, S_bar, cfg):
    """One step of Eqs. 10-15: :func:`ehf.core.recursion.step` into the buffers ``ws``.

    Takes the arguments of :func:`ehf.core.recursion.step` (``at`` a
    :class:`~ehf.core.recursion.ModelAt`, ``cfg`` a record of :data:`ehf.core.recursion.CONFIG`) and
    returns ``(status, detail, min_eig, gamma_max, gamma_used, feasible)``. The rest of
    what that function returns is left in ``ws``: ``x_next``, ``P_next``, ``Pbar_next`` and
    ``lam_next`` (where ``second``; else ``Pbar`` and ``lam`` carry over), ``x_post``,
    ``PM_inv``, ``y_full`` and ``rejected``.
    """
    n, m = N_X, N_Y
    nan = np.nan
    F, hinf, second, gamma, s_scalar = at.F, cfg.hinf, cfg.second, cfg.gamma, cfg.s_scalar
    L, L_inv, A, A_factor_inv, E, PM_inv, HtRinv, K = (ws.L, ws.L_inv, ws.A, ws.A_factor_inv,
                                                       ws.E, ws.PM_inv, ws.HtRinv, ws.K)
    q = select_rows(ws, y, at, R, P, Pbar, second, cfg.gate)
    if not hinf:                                                               # the EKF
        if not factor(P, n, L):
            return NOT_PD, P_MATRIX, nan, nan, 0.0, False
        # E holds H P H^T + R and R_inv its inverse here: the buffers of the H-infinity rungs
        # that this rung does not use
        if not covariance_form(P, q, ws.H_k, ws.R_k, ws.T, E, L, L_inv, ws.R_inv, K, PM_inv):
            return NOT_PD, R_MATRIX, nan, nan, 0.0, False
        min_eig, gamma_max, g, feasible = nan, nan, 0.0, True
    else:
        if q > 0:
            if not factor(ws.R_k, q, L):
                return NOT_PD, R_MATRIX, nan, nan, 0.0, False
            invert_factor(L, q, L_inv, ws.R_inv)
        if not factor(P, n, L):
            return NOT_PD, P_MATRIX, nan, nan, 0.0, False
        invert_factor(L, n, L_inv, ws.P_inv)
        information(ws.P_inv, ws.H_k, ws.R_inv, q, HtRinv, A)
        # A's factor is made only where it is used. With S_bar = s I, Eq. 15 needs none,
        # and where a g > 0 is used, the factor of E = A - g S_bar proves A positive
        # definite (A = E + g S_bar); only where it is not had is A factored, to use A^-1
        # or to report, as ehf.core.recursion.step does, which matrix has no factor.
        later = s_scalar > 0.0
        if not later:
            status = information_factor(A, L, A_factor_inv)
            if status != OK:
                return status, INFORMATION_MATRIX * (status == NOT_PD), nan, nan, 0.0, False
        min_eig, gamma_max = eq15_check(A, A_factor_inv, gamma, S_bar, s_scalar,
                                        ws.W, ws.T, ws.d, ws.c)                  # (15)
        feasible = min_eig > 0.0
        prior_ok = (cfg.policy != GUARDED
                    or shifted_factor_exists(ws.P_inv, gamma * (1.0 + 1.0 / GUARD), S_bar, E))
        g = eq15_policy(cfg.policy, feasible, prior_ok, gamma, gamma_max, cfg.margin)
        if g == STOP:
            if later:
                status = information_factor(A, L, A_factor_inv)
                if status != OK:
                    return status, INFORMATION_MATRIX * (status == NOT_PD), nan, nan, 0.0, False
            return EQ15_FAILED, 0, min_eig, gamma_max, gamma, False
        if g > 0.0 and shifted_factor_exists(A, g, S_bar, E):
            invert_factor(E, n, L_inv, PM_inv)                                 # P_k M_k^-1
        else:
            if later:
                status = information_factor(A, L, A_factor_inv)
                if status != OK:
                    return status, INFORMATION_MATRIX * (status == NOT_PD), nan, nan, 0.0, False
            if g != 0.0:
                return NOT_PD, EQ15_MATRIX, min_eig, gamma_max, g, feasible
            spd_inverse_from_factor(A_factor_inv, n, PM_inv)                   # E = A
        if cfg.posterior:   # (10) a-posteriori: K = P H^T (H P H^T + R)^-1, as the EKF's
            if not covariance_form(P, q, ws.H_k, ws.R_k, ws.T, E, L, L_inv, ws.R_inv, K,
                                   ws.A_inv):
                return NOT_PD, R_MATRIX, min_eig, gamma_max, g, feasible
        else:
            for i in range(n):                                                 # (10)
                for b in range(q):
                    v = 0.0
                    for j in range(n):
                        v += PM_inv[i, j] * HtRinv[j, b]
                    K[i, b] = v
    predicted_state(x, at.fx, F, at.fH, Pbar, K, ws.y_res, q, second, ws.Ky, ws.x_post,
                    ws.x_next)                                                 # (11)
    if second:
        matrix_vector(P, lam, ws.Pl)                               # P_k lam_k: (13) and (14)
        if not multiplier(ws, F, lam, g, S_bar, cfg.G_is_M, cfg.xi, q):             # (13)
            return NOT_PD, EQ13_MATRIX, min_eig, gamma_max, g, feasible
        quadratic_error(cfg.eta, Pbar, ws.Pl, ws.Pbar_next)                     # (14)
    else:
        for i in range(n):
            ws.lam_next[i] = lam[i]
            for j in range(n):
                ws.Pbar_next[i, j] = Pbar[i, j]
    predicted_matrix(F, PM_inv, Q, ws.T, ws.P_next)                            # (12)

    if not (finite_vector(ws.x_next) and finite_matrix(ws.P_next)
            and finite_matrix(ws.Pbar_next) and finite_vector(ws.lam_next)):
        return NON_FINITE, 0, min_eig, gamma_max, g, feasible
    for r in range(m):
        ws.y_full[r] = nan
    for a in range(q):
        ws.y_full[ws.rows[a]] = ws.y_res[a]
    return OK, 0, min_eig, gamma_max, g, feasible
