"""Eq. 6's energy ratio, measured: the error energy of a run over the energy of the
disturbances that produced it.

::

            sum_{k=0}^{N-1} ||x_k - xhat_k||^2_{S_bar}
    J = ----------------------------------------------------------------------------------
        ||x_0 - xhat_0||^2_{P0^-1} + sum_{k=0}^{N-1} ||w_k||^2_{Q^-1} + sum_{k=0}^{N-1} ||v_k||^2_{R^-1}

The pipeline scores every run with it (:func:`ehf.runs.scoring.energy_ratio`), and the
linear lab of :mod:`ehf.studies.guarantee` finds its worst case; which estimate and which
condition the promise ``J < 1/gamma`` needs is said there.
"""

from __future__ import annotations

import numpy as np

#: Relative tolerance for "w_k lies in the range of Q" and for the range of a semidefinite Q.
RANGE_TOL = 1e-8


# ----------------------------------------------------------------------------- the energy ratio

def _psd_factor(M, name, tol=RANGE_TOL):
    """``(B, pinv)`` of a symmetric PSD matrix: ``M = B B^T`` on its range, and ``M^+``."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {M.shape}")
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-14 * max(1.0, np.abs(M).max())):
        raise ValueError(f"{name} must be symmetric")
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    top = max(lam.max(), 0.0)
    if lam.min() < -1e-12 * max(1.0, top):
        raise ValueError(f"{name} must be positive semidefinite (smallest eigenvalue "
                         f"{lam.min():.3g})")
    keep = lam > tol * top if top > 0 else np.zeros(lam.size, dtype=bool)
    B = V[:, keep] * np.sqrt(lam[keep])
    pinv = (V[:, keep] / lam[keep]) @ V[:, keep].T
    return B, pinv


def _pd_inverse(M, name):
    M = np.atleast_2d(np.asarray(M, dtype=float))
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None
    return np.linalg.inv(M)


def error_energy(errors, S_bar):
    """The numerator of :func:`energy_ratio`: ``sum_k e_k^T S_bar e_k`` (errors (N, n))."""
    e = np.atleast_2d(np.asarray(errors, dtype=float))
    if not np.all(np.isfinite(e)):
        raise ValueError("errors must be finite")
    return quadratic_sum(e, S_bar)


def quadratic_sum(X, M):
    """``sum_k x_k^T M x_k`` over the rows of ``X`` (N, n), for an (n, n) matrix ``M``.

    One matrix product and an elementwise sum: ``einsum("ki,ij,kj->", X, M, X)`` computes
    the same, but many times slower, as a triple loop over (N, n, n).
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    return float(np.sum((X @ np.asarray(M, dtype=float)) * X))


def ratio(numerator, denominator):
    """``numerator / denominator``; 0 when both are 0, ``inf`` when only the denominator is."""
    if denominator > 0:
        return numerator / denominator
    return 0.0 if numerator == 0 else np.inf


def energy_terms(errors, S_bar, x0_error, P0, w, Q, v, R):
    """The numerator and the three denominator terms of :func:`energy_ratio`, as a dict.

    Keys ``numerator``, ``x0``, ``w``, ``v`` and ``denominator`` (``x0 + w + v``).
    """
    e = np.atleast_2d(np.asarray(errors, dtype=float))
    n = e.shape[1]
    _psd_factor(S_bar, "S_bar")                      # checks S_bar only
    S = np.atleast_2d(np.asarray(S_bar, dtype=float))
    if S.shape != (n, n):
        raise ValueError(f"S_bar must be ({n}, {n}), got {S.shape}")
    numerator = error_energy(e, S)

    e0 = np.asarray(x0_error, dtype=float).reshape(-1)
    x0_term = float(e0 @ _pd_inverse(P0, "P0") @ e0)

    W = np.asarray(w, dtype=float).reshape(-1, n)
    if not np.all(np.isfinite(W)):
        raise ValueError("w must be finite")
    Bq, Q_pinv = _psd_factor(Q, "Q")
    if W.size and Bq.shape[1] < n:         # a Q of full rank has every w in its range
        outside = W - W @ (Bq @ np.linalg.pinv(Bq)).T      # component off the range of Q
        bad = np.linalg.norm(outside, axis=1) > RANGE_TOL * np.linalg.norm(W, axis=1)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"w[{k}] has a component outside the range of Q: its energy "
                             f"||w||^2_(Q^-1) is infinite")
    w_term = quadratic_sum(W, Q_pinv)

    R = np.atleast_2d(np.asarray(R, dtype=float))
    m = R.shape[0]
    _pd_inverse(R, "R")
    V = np.asarray(v, dtype=float).reshape(-1, m)
    if np.any(np.isinf(V)):
        raise ValueError("v must be finite or NaN (missing)")
    present = ~np.isnan(V)
    if not np.any(R - np.diag(np.diagonal(R))):
        # A diagonal R weighs each present measurement on its own: (R_aa)^-1 = 1 / R_ii.
        v_term = float(np.sum(np.where(present, V, 0.0) ** 2 / np.diagonal(R)))
    else:
        v_term = _v_energy_by_pattern(V, present, R)
    return dict(numerator=numerator, x0=x0_term, w=w_term, v=v_term,
                denominator=x0_term + w_term + v_term)


def _v_energy_by_pattern(V, present, R):
    """``sum_k v_k,a^T (R_aa)^-1 v_k,a`` over the rows of V, ``a`` each row's present entries."""
    m = R.shape[0]
    v_term = 0.0
    # One solve per pattern of present measurements (at most 2^m), not one per row; each
    # pattern coded as an integer, since np.unique over boolean rows sorts slowly.
    codes = present @ (1 << np.arange(m))
    for code in np.flatnonzero(np.bincount(codes, minlength=1)):   # the patterns that occur
        pattern = (code >> np.arange(m)) & 1 == 1
        if not pattern.any():                          # missing rows contribute nothing
            continue
        # np.compress: the same rows and columns as boolean indexing, several times faster.
        rows = np.compress(pattern, np.compress(codes == code, V, axis=0), axis=1)
        R_inv = np.linalg.inv(R[np.ix_(pattern, pattern)])
        v_term += quadratic_sum(rows, R_inv)
    return v_term


def energy_ratio(errors, S_bar, x0_error, P0, w, Q, v, R):
    """The H-infinity energy ratio J of a run (Simon 2006, ch. 11; the paper's Eq. 6)::

                  sum_k e_k^T S_bar e_k
        J = -------------------------------------------------------------------
            e_0^T P0^-1 e_0 + sum_k w_k^T Q^+ w_k + sum_k v_k,a^T (R_aa)^-1 v_k,a

    with ``e_0 = x0_error = x_0 - xhat_0``. Every row given is summed: pass the errors
    ``x_k - xhat_k`` for ``k = 0 .. N-1`` of the estimate under test and ``w_0 .. w_{N-1}``,
    ``v_0 .. v_{N-1}`` (the module docstring says which estimate carries the guarantee).

    Parameters
    ----------
    errors : array_like, (N, n)
        Estimation errors ``x_k - xhat_k``.
    S_bar : array_like, (n, n)
        Error weight, symmetric positive semidefinite.
    x0_error : array_like, (n,)
        ``x_0 - xhat_0``.
    P0 : array_like, (n, n)
        Positive definite.
    w : array_like, (Nw, n)
        Process disturbances. Q may be positive **semidefinite**: the energy is then
        ``w^T Q^+ w`` (pseudo-inverse) for w in the range of Q, and a w with a component
        outside that range (infinite energy, impossible in the model) is a ValueError.
    v : array_like, (Nv, m)
        Measurement disturbances; NaN entries are missing measurements and contribute
        nothing. A row's present entries ``a`` are weighted by ``(R_aa)^-1``, the inverse of
        the sub-block of R, as the filter weights them.
    R : array_like, (m, m)
        Positive definite.

    Returns
    -------
    float
        J; 0 when numerator and denominator are both 0, ``inf`` when only the denominator is.
    """
    t = energy_terms(errors, S_bar, x0_error, P0, w, Q, v, R)
    return ratio(t["numerator"], t["denominator"])


def disturbances(model, truth, ys, f_args, h_args):
    """The disturbances a record's truth implies under ``model``: ``(w, v)``.

    ``w_k = x_k+1 - f(x_k, *f_args[k])`` for ``k < N - 1`` and 0 for the last step (it
    reaches no estimation error), ``v_k = y_k - h(x_k, *h_args[k])`` (NaN where y is
    missing). Model error (Euler steps, small angles) counts as disturbance, as it does for
    the filter. :func:`ehf.filters.fast.disturbances` is the compiled twin for CBERS-2.
    """
    truth = np.asarray(truth, dtype=float)
    ys = np.asarray(ys, dtype=float)
    w = np.zeros_like(truth)
    v = np.empty_like(ys)
    for k in range(len(truth)):
        if k + 1 < len(truth):
            w[k] = truth[k + 1] - np.asarray(model.f(truth[k], *f_args[k]), dtype=float)
        v[k] = ys[k] - np.asarray(model.h(truth[k], *h_args[k]), dtype=float)
    return w, v
