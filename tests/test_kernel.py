"""The fixed-size compiled step (ehf.core.recursion.step_into, compiled by ehf.core.kernel)
computes what ehf.core.recursion.step states.

Step by step on random inputs, for every rung, policy, S_bar form and pattern of missing or
gated measurements; whole runs are compared in tests/test_fast.py.
"""

import importlib.util
import zlib

import numpy as np
import pytest
import scipy.linalg

from ehf.core import recursion
from ehf.filters import registry
from ehf.core.recursion import BOUND, EKF_STEP, GUARDED, OK, RAISE

pytestmark = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                reason="numba not installed")
n, m = 6, 4


@pytest.fixture(scope="module")
def compiled():
    import numba

    from ehf.core import kernel  # noqa: F401 - hands the twins to numba

    @numba.njit
    def step_into(WS, y, CFG):
        return recursion.step_into(WS[0], y, CFG[0])

    def step(x, P, Pbar, lam, y, at, Q, R, S_bar, CFG):
        WS = recursion.workspace(x.size, y.size)
        recursion.load(WS, x, P, Pbar, lam, R=R, S_bar=S_bar)
        ws = WS[0]
        ws["Qj"] = Q
        for name in recursion.ModelAt._fields:
            ws[name] = getattr(at, name)
        status, detail, min_eig, gamma_max, g, feasible = step_into(WS, y, CFG)
        after = "_next" if CFG[0].second else ""       # first order: Pbar and lam carry over
        return (status, detail, min_eig, gamma_max, g, feasible, ws["x_next"].copy(),
                ws["P_next"].copy(), ws["Pbar" + after].copy(), ws["lam" + after].copy(),
                ws["x_post"].copy(), ws["PM_inv"].copy(), ws["y_full"].copy(),
                ws["rejected"].astype(bool))

    @numba.njit
    def smallest(A, start):
        n = A.shape[0]
        return recursion.smallest_eigenvalue(A, start, np.zeros((n, n)), np.zeros(n),
                                             np.zeros(n))

    return step, smallest


def spd(rng, scales):
    """A random symmetric positive definite matrix with eigenvalues ``scales``."""
    Q, _ = np.linalg.qr(rng.normal(size=(len(scales), len(scales))))
    A = Q @ np.diag(scales) @ Q.T
    return 0.5 * (A + A.T)


def case(rng, missing=(), big_residual=(), second=True, n=n, m=m):
    """A step's inputs in the scales of the CBERS-2 filter (deg, deg/h), n states and m
    measurements (CBERS-2's 6 and 4 unless told)."""
    x = rng.normal(size=n)
    P = spd(rng, 10 ** rng.uniform(-4, 0, n))
    Pbar = spd(rng, 10 ** rng.uniform(-6, -3, n)) if second else np.zeros((n, n))
    lam = rng.normal(size=n) * 0.1
    H = rng.normal(size=(m, n))
    R = np.diag(10 ** rng.uniform(-4, -2, m))
    hx = rng.normal(size=m)
    y = hx + rng.normal(size=m) * 0.01
    for r in big_residual:
        y[r] = hx[r] + 100.0
    for r in missing:
        y[r] = np.nan
    F = np.eye(n) + 0.01 * rng.normal(size=(n, n))
    fx = rng.normal(size=n)
    fH = rng.normal(size=(n, n, n)) * 1e-3
    hH = rng.normal(size=(m, n, n)) * 1e-3
    fH, hH = 0.5 * (fH + fH.transpose(0, 2, 1)), 0.5 * (hH + hH.transpose(0, 2, 1))
    Q = np.diag(10 ** rng.uniform(-7, -5, n))
    return x, P, Pbar, lam, y, fx, F, fH, hx, H, hH, Q, R


S_BARS = {"identity": np.eye(n), "scaled": 3.0 * np.eye(n),
          "attitude": np.diag([1.0] * 3 + [0.0] * 3), "graded": np.diag(10.0 ** np.arange(n))}
#: Every rung of the extended ladder, from the registry: a filter added there is tested here.
RUNGS = {f.name: f.rung for f in registry.FILTERS if f.family == "extended"}


def eq15_limit(inputs, S_bar):
    """The largest gamma Eq. 15 allows at this step: ``1 / lambda_max(A^-1 S_bar)``."""
    P, y, H, R = inputs[1], inputs[4], inputs[9], inputs[12]
    rows = ~np.isnan(y)
    A = np.linalg.inv(P) + H[rows].T @ np.linalg.inv(R[np.ix_(rows, rows)]) @ H[rows]
    return 1.0 / scipy.linalg.eigh(S_bar, A, eigvals_only=True)[-1]


def both(compiled, inputs, rung, gamma, S_bar, policy, G_is_M=True, gate=recursion.GATE):
    """``recursion.step`` and the kernel's on the same inputs and parameters."""
    x, P, Pbar, lam, y, fx, F, fH, hx, H, hH, Q, R = inputs
    m = y.size
    # R as given, even where it is not positive definite (the failure tests): the config
    # takes a valid R, and the step reads the given one.
    p = recursion.Parameters(Q=Q, R=np.eye(m), **RUNGS[rung], gamma=gamma,
                             S_bar=S_bar, infeasible=recursion.POLICIES[policy], margin=0.5,
                             G="M" if G_is_M else "I", eta=0.9, xi=1.3, gate=gate)
    args = (x, P, Pbar, lam, y, recursion.ModelAt(fx, F, fH, hx, H, hH), Q, R, S_bar)
    return recursion.step(*args, p.config[0]), compiled[0](*args, p.config)


def assert_same(ref, got):
    """``recursion.step``'s tuple against the kernel's (same values, different order)."""
    (status, detail, x_next, P_next, Pbar_next, lam_next, x_post, P_post, y_res, min_eig,
     gamma_max, g, feasible, rejected) = ref
    assert (status, detail) == got[:2]
    if status != OK:
        return
    for a, b, name in ((min_eig, got[2], "min_eig"), (gamma_max, got[3], "gamma_max"),
                       (g, got[4], "gamma_used")):
        assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, rel=1e-9), name
    assert feasible == got[5]
    for a, b, name in ((x_next, got[6], "x_next"), (P_next, got[7], "P_next"),
                       (Pbar_next, got[8], "Pbar_next"), (lam_next, got[9], "lam_next"),
                       (x_post, got[10], "x_post"), (P_post, got[11], "P M^-1")):
        scale = np.abs(a).max() + 1e-300
        assert np.abs(a - b).max() <= 1e-9 * scale, name
    np.testing.assert_allclose(y_res, got[12], rtol=1e-12, atol=0)   # NaN where unused
    np.testing.assert_array_equal(rejected, got[13])


@pytest.mark.parametrize("rung", RUNGS)
@pytest.mark.parametrize("S_bar", S_BARS)
@pytest.mark.parametrize("policy", [GUARDED, BOUND, EKF_STEP, RAISE])
def test_kernel_step_equals_recursion_step(compiled, rung, S_bar, policy):
    rng = np.random.default_rng(zlib.crc32(f"{rung} {S_bar} {policy}".encode()))
    statuses = set()
    for trial in range(12):
        missing = [(), (0,), (2, 3), (0, 1, 2, 3)][trial % 4]
        inputs = case(rng, missing=missing, second=RUNGS[rung]["second"])
        # gamma from a tenth to ten times the step's limit, so both sides of Eq. 15 are met
        gamma = eq15_limit(inputs, S_BARS[S_bar]) * 10 ** rng.uniform(-1, 1)
        ref, got = both(compiled, inputs, rung, gamma, S_BARS[S_bar], policy)
        assert_same(ref, got)
        statuses.add(ref[0])
    assert OK in statuses
    if policy == RAISE and rung != "ekf":
        assert recursion.EQ15_FAILED in statuses         # the infeasible gammas were reached


def test_kernel_gate_and_G_choice_equal_recursion(compiled):
    rng = np.random.default_rng(7)
    for big in [(1,), (0, 3)]:
        inputs = case(rng, big_residual=big)
        for G_is_M in (True, False):
            ref, got = both(compiled, inputs, "soehf", 1e-3, np.eye(n), GUARDED, G_is_M)
            assert_same(ref, got)
            assert ref[13][list(big)].all() and ref[13].sum() == len(big)


def test_kernel_reports_the_matrix_that_is_not_positive_definite(compiled):
    rng = np.random.default_rng(3)
    inputs = list(case(rng))
    inputs[1] = -inputs[1]                                # P not positive definite
    ref, got = both(compiled, tuple(inputs), "soehf", 1e-3, np.eye(n), GUARDED)
    assert ref[:2] == got[:2] == (recursion.NOT_PD, 0)


def test_smallest_eigenvalue_agrees_with_lapack_to_its_accuracy(compiled):
    """To ``eps cond(A)`` relative for positive definite A (where the start is 0) and to
    ``eps ||A||`` for indefinite ones (started below the spectrum), near-double ones included."""
    smallest = compiled[1]
    rng = np.random.default_rng(11)
    eps = np.finfo(float).eps
    for trial in range(400):
        scales = 10 ** rng.uniform(-2, 6, n)
        if trial % 3 == 0:
            scales[1] = scales[0] * (1 + 10 ** rng.uniform(-12, -1))
        A = spd(rng, scales)
        exact = np.linalg.eigvalsh(A)
        got = smallest(A, 0.0)
        assert abs(got - exact[0]) <= 64 * eps * exact[-1], trial
        B = A - rng.uniform(0.5, 2.0) * exact[0] * np.eye(n)   # indefinite or nearly
        start = -np.abs(B).sum()
        assert abs(smallest(B, start) - np.linalg.eigvalsh(B)[0]) <= 64 * eps * exact[-1]


def test_smallest_eigenvalue_falls_back_to_lapack_where_the_polynomial_overflows(compiled):
    A = spd(np.random.default_rng(5), 10.0 ** np.array([60, 61, 62, 63, 64, 65]))
    exact = np.linalg.eigvalsh(A)[0]
    assert compiled[1](A, 0.0) == pytest.approx(exact, rel=1e-9)
