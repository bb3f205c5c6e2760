"""Each compiled twin in ehf.core.recursion (marked ``compiled(of=...)``) computes what its
statement beside it computes, function by function, on random inputs (whole steps:
tests/test_kernel.py).

Tolerances follow the conditioning: products and sums to 1e-12 of their scale; factors,
inverses and solves to eps times the condition number of the matrix, with a margin.
"""

import importlib.util

import numpy as np
import pytest

from ehf.core import recursion as rc

pytestmark = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                reason="numba not installed")
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def kn():
    """The kernel's functions, each behind a compiled wrapper that returns its outputs."""
    import numba

    from ehf.core import kernel  # noqa: F401 - hands the twins to numba

    @numba.njit
    def factor(a):
        L = np.zeros_like(a)
        ok = rc.factor_into(a, a.shape[0], L)
        return L, ok

    @numba.njit
    def positive_definite(a):
        n = a.shape[0]
        return rc.positive_definite(a, np.zeros((n, n)), np.zeros(n))

    @numba.njit
    def sweep_inverse(a):
        n = a.shape[0]
        out = np.zeros_like(a)
        ok = rc.sweep_inverse_into(a, out, np.zeros(n))
        return out, ok

    @numba.njit
    def tril_inverse(L):
        out = np.zeros_like(L)
        rc.tril_inverse_into(L, L.shape[0], out)
        return out

    @numba.njit
    def spd_inverse_from_factor(L_inv):
        out = np.zeros_like(L_inv)
        rc.spd_inverse_into(L_inv, L_inv.shape[0], out)
        return out

    @numba.njit
    def trace_terms(hessians, entries, count, Pbar):
        out = np.zeros(hessians.shape[0])
        rc.trace_terms_into(hessians, entries, count, Pbar, out)
        return out

    @numba.njit
    def information(P_inv, H_k, R_inv):
        n, q = P_inv.shape[0], H_k.shape[0]
        HtRinv, A = np.zeros((n, q)), np.zeros((n, n))
        rc.information_into(P_inv, H_k, R_inv, q, HtRinv, A)
        return A, HtRinv

    @numba.njit
    def eq15_check(A, A_factor_inv, gamma, S_bar, s_scalar):
        n = A.shape[0]
        return rc.eq15_check_into(A, A_factor_inv, gamma, S_bar, s_scalar, np.zeros((n, n)),
                                  np.zeros((n, n)), np.zeros(n), np.zeros(n))

    @numba.njit
    def _covariance_form(WS, q):
        return rc.covariance_form(WS[0], q, True)

    def covariance_form(P, H_k, R_k, y_res):
        """Its K y~ and P M^-1, given the rows in use (the step reads H P from select_rows)."""
        WS = rc.workspace()
        ws, q = WS[0], H_k.shape[0]
        ws["P"], ws["H_k"][:q], ws["R_k"][:q, :q], ws["y_res"][:q] = P, H_k, R_k, y_res
        ws["HP"][:q] = H_k @ P
        ok = _covariance_form(WS, q)
        return ok, ws["Ky"].copy(), ws["PM_inv"].copy()

    @numba.njit
    def _predicted_state(WS, second):
        rc.predicted_state_into(WS[0], second)

    def predicted_state(x, fx, F, fH, Pbar, Ky, second):
        WS = rc.workspace()
        ws = WS[0]
        ws["x"], ws["fx"], ws["F"], ws["fH"], ws["Pbar"], ws["Ky"] = x, fx, F, fH, Pbar, Ky
        _predicted_state(WS, second)
        return ws["x_post"].copy(), ws["x_next"].copy()

    @numba.njit
    def predicted_matrix(F, PM_inv, Q):
        n = F.shape[0]
        T, out = np.zeros((n, n)), np.zeros((n, n))
        rc.predicted_matrix_into(F, PM_inv, Q, T, out)
        return out

    @numba.njit
    def _multiplier(WS, F, P, lam, g, S_bar, G_is_M, xi, q):
        ws = WS[0]
        rc.matrix_vector(P, lam, ws.Pl)
        return rc.multiplier_into(ws, F, lam, g, S_bar, G_is_M, xi, q)

    def multiplier(F, P, lam, g, S_bar, G_is_M, xi, HtRinv, H_k, y_res):
        WS = rc.workspace()
        ws, q = WS[0], H_k.shape[0]
        ws["HtRinv"][:, :q], ws["H_k"][:q], ws["y_res"][:q] = HtRinv, H_k, y_res
        ok = _multiplier(WS, F, P, lam, g, S_bar, G_is_M, xi, q)
        return ok, ws["lam_next"].copy()

    @numba.njit
    def quadratic_error(eta, Pbar, P, lam):
        n = P.shape[0]
        Pl, out = np.zeros(n), np.zeros((n, n))
        rc.matrix_vector(P, lam, Pl)
        rc.quadratic_error_into(eta, Pbar, Pl, out)
        return out

    @numba.njit
    def shifted_factor_exists(a, shift, S_bar):
        return rc.shifted_factor_exists(a, shift, S_bar, np.zeros_like(a))

    @numba.njit
    def _select_rows(WS, y, second, gate, need_HP):
        return rc.select_rows(WS[0], y, second, gate, need_HP)

    def select_rows(y, hx, H, hH, R, P, Pbar, second, gate, need_HP=False):
        WS = rc.workspace(P.shape[0], R.shape[0])
        ws = WS[0]
        ws["hx"], ws["H"], ws["hH"], ws["R"], ws["P"], ws["Pbar"] = hx, H, hH, R, P, Pbar
        q = _select_rows(WS, y, second, gate, need_HP)
        return (ws["rows"][:q].copy(), ws["y_res"][:q].copy(), ws["rejected"].astype(bool),
                ws["HP"][:q].copy())

    @numba.njit
    def substep_Q(QS_j, Q, i, GQ_j, Q_gap):
        out = np.zeros_like(Q)
        rc.substep_Q(out, QS_j, Q, i, GQ_j, Q_gap)
        return out

    return dict(substep_Q=substep_Q, factor=factor, positive_definite=positive_definite,
                sweep_inverse=sweep_inverse,
                tril_inverse=tril_inverse,
                spd_inverse_from_factor=spd_inverse_from_factor, trace_terms=trace_terms,
                information=information, eq15_check=eq15_check, covariance_form=covariance_form,
                predicted_state=predicted_state, predicted_matrix=predicted_matrix,
                multiplier=multiplier, quadratic_error=quadratic_error,
                shifted_factor_exists=shifted_factor_exists, select_rows=select_rows)


def spd(rng, n, low=-3.0, high=1.0):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Q @ np.diag(10 ** rng.uniform(low, high, n)) @ Q.T
    return 0.5 * (A + A.T)


def close(a, b, tol):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    assert np.abs(a - b).max() <= tol * (np.abs(a).max() + 1e-300)


SIZES = [(rc.N_X, rc.N_Y)]        # the sizes the twins are compiled for


@pytest.mark.parametrize("n,m", SIZES)
def test_linear_algebra_twins(kn, n, m):
    rng = np.random.default_rng(n * 10 + m)
    for _ in range(10):
        A = spd(rng, n)
        cond = np.linalg.cond(A)
        L_ref, ok_ref = rc.cholesky(A)
        L, ok = kn["factor"](A)
        assert ok and ok_ref
        close(L_ref, L, 64 * EPS * cond)
        close(rc.tril_inverse(L_ref), kn["tril_inverse"](L_ref), 64 * EPS * cond)
        L_inv = rc.tril_inverse(L_ref)
        close(rc.spd_inverse_from_factor(L_inv), kn["spd_inverse_from_factor"](L_inv), 1e-12)
        B = A - 2 * np.linalg.eigvalsh(A).max() * np.eye(n)     # indefinite: no factor
        assert rc.cholesky(B)[1] is False and not kn["factor"](B)[1]
        assert kn["positive_definite"](A) and not kn["positive_definite"](B)
        # the inverse by sweeps: the factor's inverse, and its verdict
        inverse, ok = kn["sweep_inverse"](A)
        assert ok and np.array_equal(inverse, inverse.T)
        close(rc.spd_inverse_from_factor(rc.tril_inverse(L_ref)), inverse, 64 * EPS * cond)
        assert not kn["sweep_inverse"](B)[1]
        # just either side of singular, and not finite
        smallest = np.linalg.eigvalsh(A).min()
        for shift, verdict in ((0.999, True), (1.001, False)):
            assert kn["positive_definite"](A - shift * smallest * np.eye(n)) is verdict
            assert kn["sweep_inverse"](A - shift * smallest * np.eye(n))[1] is verdict
        assert not kn["positive_definite"](np.where(A == A[0, 0], np.nan, A))


@pytest.mark.parametrize("n,m", SIZES)
def test_equation_twins(kn, n, m):
    rng = np.random.default_rng(100 + n * 10 + m)
    for _ in range(10):
        P, Pbar = spd(rng, n), spd(rng, n, -6, -3)
        lam, x = 0.1 * rng.normal(size=n), rng.normal(size=n)
        F = np.eye(n) + 0.05 * rng.normal(size=(n, n))
        H, R = rng.normal(size=(m, n)), np.diag(10 ** rng.uniform(-3, -1, m))
        Q = np.diag(10 ** rng.uniform(-6, -4, n))
        y_res, fx = 0.01 * rng.normal(size=m), rng.normal(size=n)
        fH = rng.normal(size=(n, n, n)) * 1e-3
        R_inv = np.linalg.inv(R)
        P_inv = np.linalg.inv(P)
        # the second-order terms of Eq. 11: over every entry, and over the structural
        # non-zeros only (the others zero, as the generated Hessians have them)
        hessians = 0.5 * (fH + fH.transpose(0, 2, 1))
        every = np.argwhere(np.ones_like(hessians, dtype=bool))
        close(rc.trace_terms(hessians, np.arange(n), Pbar),
              kn["trace_terms"](hessians, every, len(every), Pbar), 1e-12)
        sparse = hessians * (rng.uniform(size=hessians.shape) < 0.1)
        some = np.argwhere(sparse != 0)
        close(rc.trace_terms(sparse, np.arange(n), Pbar),
              kn["trace_terms"](sparse, some, len(some), Pbar), 1e-12)
        # Eqs. 10, 12, 15: the information matrix
        A_ref, HtRinv_ref = rc.information(P_inv, H, R_inv)
        A, HtRinv = kn["information"](P_inv, H, R_inv)
        close(A_ref, A, 1e-12)
        close(HtRinv_ref, HtRinv, 1e-12)
        # Eq. 15, S_bar = s I and a graded S_bar
        ca_inv = rc.tril_inverse(rc.cholesky(A_ref)[0])
        cond = np.linalg.cond(A_ref)
        for S_bar, s in ((2.0 * np.eye(n), 2.0), (np.diag(10.0 ** np.arange(n) / n), 0.0)):
            gamma = 0.3 / np.linalg.eigvalsh(ca_inv @ S_bar @ ca_inv.T).max()
            ref, got = rc.eq15_check(A_ref, ca_inv, gamma, S_bar, s), \
                kn["eq15_check"](A_ref, ca_inv, gamma, S_bar, s)
            assert got[0] == pytest.approx(ref[0], rel=64 * EPS * cond)
            assert got[1] == pytest.approx(ref[1], rel=64 * EPS * cond)
            # the guard's a-priori test
            for shift in (0.5 / np.linalg.eigvalsh(P @ S_bar).max(),
                          2.0 / np.linalg.eigvalsh(P @ S_bar).max()):
                assert kn["shifted_factor_exists"](P_inv, shift, S_bar) == \
                    rc.prior_allows(P_inv, shift, S_bar)
        # the EKF's P M^-1 and K by the matrix inversion lemma (Eqs. 10, 12 at gamma = 0)
        PM_ref = rc.spd_inverse_from_factor(ca_inv)
        K_ref = rc.gain(PM_ref, HtRinv_ref)
        ok, Ky, PM = kn["covariance_form"](P, H, R, y_res)
        assert ok
        # two algorithms: the reference forms P^-1 and inverts A, the kernel factors
        # H P H^T + R; they differ by the rounding of both, eps cond(P) cond(A)
        both = 64 * EPS * cond * np.linalg.cond(P)
        close(PM_ref, PM, both)
        close(K_ref @ y_res, Ky, both)
        # Eq. 11, first and second order (from K y~, the only use of K)
        for second in (False, True):
            x_post, x_next = kn["predicted_state"](x, fx, F, fH, Pbar, K_ref @ y_res, second)
            close(rc.predicted_state(fx, F, K_ref, y_res, fH, Pbar, second), x_next, 1e-12)
            close(x + K_ref @ y_res, x_post, 1e-12)
        # Eq. 12, and the process weight of sub-step i across a bridged gap
        close(rc.predicted_matrix(F, PM_ref, Q), kn["predicted_matrix"](F, PM_ref, Q), 1e-12)
        Q_gap = spd(rng, n, -8, -6)
        for i in (0, 3):
            close(1.7 * Q + rc.gap_weight(i, 0.25, Q_gap), kn["substep_Q"](1.7, Q, i, 0.25, Q_gap),
                  1e-15)
        # Eq. 13, G = M and G = I (M formed here, as recursion.step forms it)
        g, S_bar = 0.1, np.eye(n)
        M = np.eye(n) - g * S_bar @ P + HtRinv_ref @ H @ P
        cond_F = np.linalg.cond(F @ F.T + 1.3 * np.eye(n))
        for G_is_M, G in ((True, M), (False, np.eye(n))):
            lam_ref, ok_ref = rc.multiplier(F, G, lam, HtRinv_ref, y_res, 1.3)
            ok, lam_next = kn["multiplier"](F, P, lam, g, S_bar, G_is_M, 1.3, HtRinv_ref, H,
                                            y_res)
            assert ok and ok_ref
            close(lam_ref, lam_next, 1e3 * EPS * cond_F * np.linalg.cond(P))
        # Eq. 14
        close(rc.quadratic_error(0.9, Pbar, P, lam), kn["quadratic_error"](0.9, Pbar, P, lam),
              1e-12)


def test_measurement_rows_twin(kn):
    """The kernel's select_rows is recursion's available_rows, residual and innovation_gate
    in one pass: the same rows, residuals (second-order term included) and rejections."""
    rng = np.random.default_rng(7)
    n, m = 6, 4
    for trial in range(20):
        P, Pbar = spd(rng, n), spd(rng, n, -6, -3)
        H, R = rng.normal(size=(m, n)), np.diag(10 ** rng.uniform(-3, -1, m))
        hx = rng.normal(size=m)
        hH = rng.normal(size=(m, n, n)) * 1e-3
        hH = 0.5 * (hH + hH.transpose(0, 2, 1))
        y = hx + 0.01 * rng.normal(size=m)
        y[trial % m] = np.nan if trial % 3 == 0 else hx[trial % m] + 50.0   # missing / outlier
        for second in (False, True):
            rows = rc.available_rows(y)
            res = rc.residual(y, hx, hH, Pbar, rows, second)
            kept, kept_res, rejected = rc.innovation_gate(rows, res, H, R, P, rc.GATE)
            got_rows, got_res, got_rej, HP = kn["select_rows"](y, hx, H, hH, R, P, Pbar, second,
                                                               rc.GATE)
            np.testing.assert_array_equal(kept, got_rows)
            np.testing.assert_allclose(kept_res, got_res, rtol=1e-12)
            np.testing.assert_array_equal(rejected, got_rej)
            close(H[kept] @ P, HP, 1e-12)                 # the rows of H P the gain reuses
            # the gate off: every present row, with H P only where asked for
            got_rows, got_res, got_rej, HP = kn["select_rows"](y, hx, H, hH, R, P, Pbar, second,
                                                               np.inf, True)
            np.testing.assert_array_equal(rows, got_rows)
            np.testing.assert_allclose(res, got_res, rtol=1e-12)
            assert not got_rej.any()
            close(H[rows] @ P, HP, 1e-12)


#: The twins the tests above hold equal to their statements (step_into: tests/test_kernel.py).
TESTED = {"factor_into", "positive_definite", "sweep_inverse_into", "tril_inverse_into",
          "spd_inverse_into", "trace_terms_into", "select_rows", "information_into",
          "covariance_form", "eq15_check_into", "predicted_state_into", "predicted_matrix_into",
          "multiplier_into", "quadratic_error_into", "shifted_factor_exists", "substep_Q",
          "step_into"}


def test_every_twin_is_tested_and_stands_beside_its_statement():
    """A twin added to ehf.core.recursion without a test here fails this; and each twin is
    defined after its statements in the same module (where a reader finds the pair)."""
    import inspect
    twins = {fn.__name__: fn for fn, _ in rc.COMPILED if fn.twin_of is not None}
    assert set(twins) == TESTED
    for name, fn in twins.items():
        line = inspect.getsourcelines(fn)[1]
        for statement in fn.twin_of:
            assert statement.__module__ == fn.__module__ == rc.__name__, name
            assert inspect.getsourcelines(statement)[1] < line, name
