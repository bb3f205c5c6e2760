"""The H-infinity filter's worst-case promise (Simon 2006, ch. 11; the paper's Eq. 6), measured.

``J = sum_k ||x_k - xhat_k||^2_Sbar / (||x_0 - xhat_0||^2_{P0^-1} + sum_k ||w_k||^2_{Q^-1}
+ sum_k ||v_k||^2_{R^-1})``, k = 0 .. N-1, on linear models, for the package's EHF and EKF
(innovation gate off, Eq. 15 failures raise). What holds (``ehf.studies.guarantee``):

* the **predicted** estimate (``filter.x`` before step k) has ``J < 1/gamma`` for every
  disturbance when the **a-priori** condition ``P_k^-1 - gamma Sbar > 0`` holds at every step;
* Eq. 15 at every step is **not** enough (findings below), and the **filtered** estimate
  (``x_post``, ``RunResult.x``) has no such guarantee;
* the Kalman filter at the same gamma exceeds ``1/gamma``: the promise is the H-inf filter's.
"""

import numpy as np
import pytest
import scipy.linalg as sl

from ehf.filters.extended import FilterError
from ehf.studies.guarantee import (adversarial_disturbances, energy_ratio, energy_terms, gamma_limits,
                           linear_filter, linear_system, quadratic_sum, run_filter, simulate)

# A 2-state linear model (position-like state observed, rate-like state not), N = 25 steps.
F = np.array([[1.0, 0.1], [0.0, 0.95]])
H = np.array([[1.0, 0.0]])
Q = np.diag([0.02, 0.05])
R = np.array([[0.5]])
P0 = np.eye(2)
N = 25
GAMMA = 0.2        # a-priori condition (and so Eq. 15) at every step: gamma_prior = 0.2167
GAMMA_GAP = 0.23   # Eq. 15 at every step (gamma_eq15 = 0.2442), a-priori condition not


@pytest.fixture(scope="module")
def hinf():
    return adversarial_disturbances(F, H, Q, R, P0, GAMMA, N)


@pytest.fixture(scope="module")
def kalman():
    return adversarial_disturbances(F, H, Q, R, P0, 0.0, N)


def _weights(Qm, Rm, P0m, n_steps):
    return sl.block_diag(np.linalg.inv(P0m), *[np.linalg.inv(Qm)] * n_steps,
                         *[np.linalg.inv(Rm)] * n_steps)


# ----------------------------------------------------------------------------- (a) by hand

def test_energy_ratio_by_hand():
    """Two scalar steps, the arithmetic alone.

    errors = [1, 2], S = 2: numerator 2 (1 + 4) = 10.
    x0_error = 1, P0 = 4: 1/4.  w = [0.5, -1], Q = 0.5: (0.25 + 1) / 0.5 = 2.5.
    v = [0.5, NaN], R = 0.25: 0.25 / 0.25 = 1, the missing one 0.
    J = 10 / (0.25 + 2.5 + 1) = 10 / 3.75 = 8/3.
    """
    args = ([[1.0], [2.0]], [[2.0]], [1.0], [[4.0]], [[0.5], [-1.0]], [[0.5]],
            [[0.5], [np.nan]], [[0.25]])
    t = energy_terms(*args)
    assert (t["numerator"], t["x0"], t["w"], t["v"]) == pytest.approx((10.0, 0.25, 2.5, 1.0))
    assert energy_ratio(*args) == pytest.approx(8.0 / 3.0, rel=1e-14)


def test_quadratic_sum():
    """``sum_k x_k^T M x_k``: by hand, and against einsum for a matrix that is not symmetric."""
    assert quadratic_sum([[1.0, 2.0], [0.0, -1.0]], [[2.0, 1.0], [0.0, 3.0]]) == 2 + 2 + 12 + 3
    rng = np.random.default_rng(0)
    X, M = rng.normal(size=(50, 4)), rng.normal(size=(4, 4))
    assert quadratic_sum(X, M) == pytest.approx(np.einsum("ki,ij,kj->", X, M, X), rel=1e-13)
    assert quadratic_sum(X[:1], M) == pytest.approx(X[0] @ M @ X[0], rel=1e-13)


def test_scalar_filter_two_steps_by_hand():
    """The EHF on x_{k+1} = x_k + w_k, y_k = x_k + v_k; P0 = Q = R = S = 1, gamma = 1/2.

    Step 0: E_0 = 1/P0 - gamma + 1/R = 1.5, K_0 = 1/1.5 = 2/3, P_1 = 1/E_0 + Q = 5/3.
    Step 1: E_1 = 3/5 - 1/2 + 1 = 1.1, K_1 = 10/11.
    Disturbances x_0 = 1 (xhat_0 = 0), w = [0.5, 0], v = [0.5, 0]:
      y_0 = 1.5, xhat_1 = 0 + (2/3)(1.5) = 1, x_1 = 1.5;
      predicted errors e_0 = 1, e_1 = 0.5: numerator 1 + 0.25 = 1.25;
      denominator 1 + 0.25 + 0.25 = 1.5, so J = 1.25 / 1.5 = 5/6 < 1/gamma = 2.
      Filtered: x_post_0 = 1 (e = 0); y_1 = 1.5, x_post_1 = 1 + (10/11)(0.5) = 16/11
      (e = 1/22). A-priori condition: 1/P_0 - gamma = 1/2 and 1/P_1 - gamma = 1/10 > 0.
    """
    one = [[1.0]]
    truth, ys = simulate(one, one, [1.0], [[0.5], [0.0]], [[0.5], [0.0]])
    filt = linear_filter(one, one, one, one, one, 0.5)
    r = run_filter(filt, truth, ys)
    assert r.predicted.ravel() == pytest.approx([1.0, 0.5], abs=1e-14)
    assert r.filtered.ravel() == pytest.approx([0.0, 1.0 / 22.0], abs=1e-14)
    assert r.prior_min_eig == pytest.approx([0.5, 0.1], abs=1e-14)
    assert r.eq15_min_eig == pytest.approx([1.5, 1.1], abs=1e-14)
    assert filt.P[0, 0] == pytest.approx(1.0 / 1.1 + 1.0)       # P_2 = 1/E_1 + Q
    J = energy_ratio(r.predicted, one, [1.0], one, [[0.5], [0.0]], one, [[0.5], [0.0]], one)
    assert J == pytest.approx(5.0 / 6.0, rel=1e-14)


def test_energy_ratio_semidefinite_Q_and_missing_rows():
    """Q = diag(2, 0): w in its range is weighted by the pseudo-inverse, w outside it has
    infinite energy (refused). A half-missing v row is weighted by its R sub-block."""
    S, Qs = np.eye(2), np.diag([2.0, 0.0])
    R2 = np.array([[1.0, 0.5], [0.5, 2.0]])
    t = energy_terms([[1.0, 1.0]], S, [0.0, 0.0], np.eye(2), [[2.0, 0.0]], Qs,
                     [[np.nan, 4.0]], R2)
    assert (t["numerator"], t["w"], t["v"]) == pytest.approx((2.0, 2.0, 8.0))
    with pytest.raises(ValueError, match="outside the range of Q"):
        energy_ratio([[1.0, 1.0]], S, [0.0, 0.0], np.eye(2), [[2.0, 1e-3]], Qs,
                     [[0.0, 0.0]], R2)


@pytest.mark.parametrize("R", [np.diag([0.5, 2.0, 4.0]),
                               np.array([[1.0, 0.3, 0.0], [0.3, 2.0, -0.4], [0.0, -0.4, 3.0]])])
def test_measurement_energy_row_by_row(R):
    """The v term, diagonal R or not, against its definition: row by row, each row's present
    entries a weighted by (R_aa)^-1."""
    rng = np.random.default_rng(3)
    v = rng.normal(size=(40, 3))
    v[rng.random((40, 3)) < 0.4] = np.nan
    expected = 0.0
    for row in v:
        a = ~np.isnan(row)
        if a.any():
            expected += row[a] @ np.linalg.solve(R[np.ix_(a, a)], row[a])
    t = energy_terms(np.zeros((1, 2)), np.eye(2), [0.0, 0.0], np.eye(2), np.zeros((1, 2)),
                     np.eye(2), v, R)
    assert t["v"] == pytest.approx(expected, rel=1e-13)


# ----------------------------------------------------------------------------- (b) H-inf holds

def test_hinf_bound_holds_for_200_random_sequences(hinf):
    """Eq. 15 and the a-priori condition at every step; J < 1/gamma for 200 sequences of
    varied shape (Gaussian, with each disturbance class scaled by up to 1e+-2), each
    simulated and filtered, and never above the worst case."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for i in range(200):
        rec = linear_system(F, H, Q, R, np.zeros(2), P0, N, seed=i)
        a, b, c = 10.0 ** rng.uniform(-2, 2, 3)
        e0, w, v = a * (rec.truth[0]), b * rec.w, c * rec.v
        if i % 4 == 1:                          # slowly varying (low-frequency) noise
            w = np.cumsum(w, axis=0) / np.sqrt(np.arange(1, N + 1))[:, None]
        truth, ys = simulate(F, H, e0, w, v)
        r = run_filter(linear_filter(F, H, Q, R, P0, GAMMA), truth, ys)
        assert r.feasible.all() and (r.prior_min_eig > 0).all()
        J = energy_ratio(r.predicted, np.eye(2), e0, P0, w, Q, v, R)
        worst = max(worst, J)
    assert worst < 1.0 / GAMMA
    assert worst <= hinf.J_max * (1 + 1e-9)


def test_hinf_worst_case_is_below_the_bound(hinf):
    """The exact worst case (largest generalised eigenvalue of (T^T S T, W)): 4.859 < 5."""
    assert hinf.feasible and hinf.prior_ok
    lam = sl.eigh(hinf.T.T @ hinf.T, _weights(Q, R, P0, N), eigvals_only=True).max()
    assert hinf.J_max == pytest.approx(lam, rel=1e-9)
    assert hinf.J_realised == pytest.approx(hinf.J_max, rel=1e-9)   # a real run attains it
    assert hinf.J_max == pytest.approx(4.8589, abs=1e-3)
    assert hinf.J_max < 1.0 / GAMMA


# ----------------------------------------------------------------------------- (c) the KF does not

def test_kalman_filter_worst_case_exceeds_the_bound(kalman, hinf):
    """Same model, same gamma: the Kalman filter's worst case is 7.341 > 1/gamma = 5, and its
    worst sequence, fed to the H-inf filter, stays below 5."""
    assert kalman.J_max == pytest.approx(7.3414, abs=1e-3)
    assert kalman.J_max > 1.0 / GAMMA
    assert kalman.J_realised == pytest.approx(kalman.J_max, rel=1e-9)
    truth, ys = simulate(F, H, kalman.x0_error, kalman.w, kalman.v)
    r = run_filter(linear_filter(F, H, Q, R, P0, GAMMA), truth, ys)
    J = energy_ratio(r.predicted, np.eye(2), kalman.x0_error, P0, kalman.w, Q, kalman.v, R)
    assert J < 1.0 / GAMMA


# ----------------------------------------------------------------------------- (d) sanity

def test_gradient_ascent_never_beats_the_eigenvalue(hinf, kalman):
    """Every point the ascent evaluated (simulated and filtered) is at most J_max, and the
    ascent gets close to it, so J_max is the maximum and is attained."""
    for wc in (hinf, kalman):
        assert wc.ascent_max <= wc.J_max * (1 + 1e-9)
        assert wc.ascent.max() >= 0.99 * wc.J_max


def test_semidefinite_Q_and_missing_measurements():
    """Q with a noise-free state and measurements missing at some steps: the worst case
    keeps w in the range of Q, leaves missing v out, is realised by a run, and stays below
    1/gamma under the a-priori condition."""
    Qs = np.diag([0.03, 0.0])
    H2 = np.array([[1.0, 0.0], [0.5, 1.0]])
    R2 = np.array([[0.5, 0.1], [0.1, 1.0]])
    n_steps = 12
    missing = np.zeros((n_steps, 2), dtype=bool)
    missing[3:6, 1] = True
    missing[8, :] = True
    g_prior, g_eq15 = gamma_limits(F, H2, Qs, R2, P0, n_steps, missing=missing)
    gamma = 0.9 * g_prior
    wc = adversarial_disturbances(F, H2, Qs, R2, P0, gamma, n_steps, missing=missing)
    assert wc.feasible and wc.prior_ok
    assert np.all(wc.w[:, 1] == 0.0)
    assert np.all(np.isnan(wc.v[missing])) and not np.any(np.isnan(wc.v[~missing]))
    assert wc.J_realised == pytest.approx(wc.J_max, rel=1e-9)
    assert wc.ascent_max <= wc.J_max * (1 + 1e-9)
    assert wc.J_max < 1.0 / gamma


# ----------------------------------------------------------------------------- findings

def test_finding_eq15_at_every_step_is_not_enough():
    """gamma = 0.23: Eq. 15 holds at all 25 steps (the filter runs under "raise"), the
    a-priori condition P_k^-1 - gamma S > 0 fails at steps 5-9 (it holds again from step 10:
    failing at one step is enough), and the worst case is
    J = 58.57 = 13.5 / gamma, realised by a run."""
    g_prior, g_eq15 = gamma_limits(F, H, Q, R, P0, N)
    assert g_prior < GAMMA_GAP < g_eq15
    wc = adversarial_disturbances(F, H, Q, R, P0, GAMMA_GAP, N, starts=1, iterations=3)
    assert wc.feasible and not wc.prior_ok
    assert np.flatnonzero(wc.prior_min_eig <= 0)[0] == 5
    assert wc.J_max == pytest.approx(58.568, abs=1e-2)
    assert wc.J_realised > 13 / GAMMA_GAP


def test_finding_k0_term_alone_breaks_the_bound():
    """One step, S = P0 = 1, R = 0.1, gamma = 1.5: Eq. 15 holds (1 + 10 - 1.5 > 0), the
    a-priori condition does not (1 - 1.5 < 0), and e_0 alone gives J = 1 > 1/gamma."""
    wc = adversarial_disturbances([[1.0]], [[1.0]], [[1.0]], [[0.1]], [[1.0]], 1.5, 1)
    assert wc.feasible and not wc.prior_ok
    assert wc.J_max == pytest.approx(1.0, rel=1e-12) and wc.J_max > wc.bound


def test_finding_filtered_estimate_has_no_guarantee():
    """One scalar step, P0 = 1, R = 10, gamma = 0.99: both conditions hold; the predicted
    estimate has J_max = P0 = 1 < 1/gamma = 1.0101, the filtered x_post (RunResult.x) has
    J_max = ((1 - K)^2 P0 + K^2 R) = (a^2 + b) / (a + b)^2 with a = 1/P0 - gamma = 0.01,
    b = 1/R = 0.1: 0.1001 / 0.0121 = 8.27."""
    args = ([[1.0]], [[1.0]], [[1.0]], [[10.0]], [[1.0]], 0.99, 1)
    pred = adversarial_disturbances(*args, starts=1, iterations=3)
    filt = adversarial_disturbances(*args, estimate="filtered", starts=1, iterations=3)
    assert pred.prior_ok and pred.feasible
    assert pred.J_max == pytest.approx(1.0, rel=1e-12) and pred.J_max < pred.bound
    assert filt.J_max == pytest.approx(0.1001 / 0.0121, rel=1e-10)
    assert filt.J_max > 8 * filt.bound


def random_systems(seed, count, steps, F_scale):
    """``count`` random systems of 1-3 states and 1-2 measurements, each as
    ``(F, H, Q, R, P0, S_bar, steps)`` with a number of steps in ``range(*steps)``."""
    rng = np.random.default_rng(seed)

    def spd(k):
        a = rng.normal(size=(k, k))
        return a @ a.T + 0.1 * np.eye(k)

    for _ in range(count):
        n, m = int(rng.integers(1, 4)), int(rng.integers(1, 3))
        N = int(rng.integers(*steps))
        F, H = F_scale * rng.normal(size=(n, n)), rng.normal(size=(m, n))
        yield F, H, 0.3 * spd(n), 0.5 * spd(m), spd(n), 0.5 * spd(n), N


def test_the_a_priori_condition_decides_on_random_systems():
    """Random 1-3 state systems: at 0.9 gamma_prior the predicted worst case is below
    1/gamma; between gamma_prior and gamma_eq15 (Eq. 15 at every step, the a-priori
    condition not) it is above. gamma_limits agrees with the filter's own Eq. 15 check."""
    gaps = 0
    for Fr, Hr, Qr, Rr, P0r, Sr, steps in random_systems(3, 12, (3, 9), 0.7):
        g_prior, g_eq15 = gamma_limits(Fr, Hr, Qr, Rr, P0r, steps, S_bar=Sr)
        ok = adversarial_disturbances(Fr, Hr, Qr, Rr, P0r, 0.9 * g_prior, steps, S_bar=Sr,
                                      starts=0)
        assert ok.feasible and ok.prior_ok and ok.J_max < ok.bound
        with pytest.raises(FilterError, match="Eq. 15 fails"):
            adversarial_disturbances(Fr, Hr, Qr, Rr, P0r, 1.01 * g_eq15, steps, S_bar=Sr,
                                     starts=0)
        if g_eq15 > 1.05 * g_prior:
            gaps += 1
            g = 0.5 * (g_prior + g_eq15)
            bad = adversarial_disturbances(Fr, Hr, Qr, Rr, P0r, g, steps, S_bar=Sr, starts=0)
            assert bad.feasible and not bad.prior_ok and bad.J_max > bad.bound
    assert gaps >= 3


# ----------------------------------------------------------------------------- CBERS-2 runs

def test_compare_reports_the_energy_ratio_and_says_no_bound_covers_a_nonlinear_run():
    """On the shipped record: J of every filter, from the compiled disturbances, equals the
    one computed here by hand from the Python ones; the gamma is reported, but no bound:
    CBERS-2's model is nonlinear, so no theorem covers the run (issue: metrics.csv used to
    print 1/gamma beside J as if it did)."""
    from ehf import data
    from ehf.runs import pipeline, scoring
    from ehf.studies import guarantee
    from ehf.runs.options import Options
    record = data.load(data.shipped())
    options = Options(gamma=1e-3)
    _, metrics, results = pipeline.compare(record, options=options)
    first = metrics.drop_duplicates("filter").set_index("filter")
    assert not metrics["bound_applies"].any() and metrics["energy_bound"].isna().all()
    assert first.loc["ekf", "gamma"] == 0.0 and first.loc["soehf", "gamma"] == 1e-3
    a = pipeline.arrays(record)
    n = 400                                       # the Python twin on the first steps
    w_py, v_py = guarantee.disturbances(options.model(), a.truth[:n], a.y[:n],
                                        list(zip(a.u, a.dt))[:n], [(s,) for s in a.s][:n])
    w, v, weights = scoring.energy(a, options)
    np.testing.assert_allclose(w[:n - 1], w_py[:n - 1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v[:n], v_py, rtol=1e-12, atol=1e-15)
    S_bar, x0_error, P0, Q, R = weights
    for name in ("ekf", "soehf"):
        J = guarantee.energy_ratio(results[name].x_prior - a.truth, S_bar, x0_error, P0, w, Q,
                                   v, R)
        assert first.loc[name, "energy_ratio"] == pytest.approx(J, rel=1e-12)
        assert 0 < J < 1.0 / options.gamma           # far below, though nothing promises it


def _linear_run(policy="guard", filter="ehf", gamma=0.05):
    """A guarded run of ``filter`` on a 2-state linear model, with the options that made it."""
    from types import SimpleNamespace
    from ehf.core.recursion import Parameters, State
    from ehf.filters import extended, registry
    from ehf.models.examples import Linear
    from ehf.runs.options import Options
    rng = np.random.default_rng(3)
    model = Linear(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.0]]))
    ys = rng.normal(size=(40, 1))
    p = Parameters(Q=0.01 * np.eye(2), R=np.eye(1), gamma=gamma, infeasible=policy,
                   **registry.get(filter).rung)
    result, _ = extended.run(model, p, State.initial(np.zeros(2), np.eye(2)), ys)
    a = SimpleNamespace(t=np.arange(40.0), substeps=np.ones(40, dtype=np.int64))
    return result, a, Options(gamma=gamma, infeasible=policy)


def test_the_bound_applies_only_where_its_theorem_covers_the_run():
    """bound_applies: a linear model, an H-infinity filter that ran its own gamma at every
    step, nothing gated, no gap, and the condition of its estimate: the guard's a-priori
    test for the paper's filters, Eq. 15 for the a-posteriori EHF. Each condition, broken
    alone, makes it False."""
    from ehf.runs.scoring import bound_applies
    result, a, options = _linear_run()
    assert np.all(result.gamma_used == 0.05)
    assert bound_applies("ehf", options, result, a, linear=True)
    assert not bound_applies("ehf", options, result, a, linear=False)
    assert not bound_applies("ehf", options, result, a)          # the options' CBERS-2 model
    assert not bound_applies("ekf", options, result, a, linear=True)
    for field, index in (("gamma_used", 7), ("rejected", (7, 0))):
        broken = result.head(len(result.x))
        getattr(broken, field)[index] = 0.0 if field == "gamma_used" else True
        assert not bound_applies("ehf", options, broken, a, linear=True), field
    gap = type(a)(t=a.t, substeps=a.substeps.copy())
    gap.substeps[5] = 3
    assert not bound_applies("ehf", options, result, gap, linear=True)
    assert not bound_applies("ehf", options, result.head(20), a, linear=True)
    # Eq. 15 at every step is not the paper's filter's condition: without the guard's test,
    # no promise; for the a-posteriori EHF it is the condition.
    bounded, a, bounded_options = _linear_run(policy="bound")
    assert bounded.feasible.all() and not bound_applies("ehf", bounded_options, bounded, a,
                                                         linear=True)
    post, a, post_options = _linear_run(policy="bound", filter="aehf")
    assert post.feasible.all() and bound_applies("aehf", post_options, post, a, linear=True)
    post.feasible[3] = False
    assert not bound_applies("aehf", post_options, post, a, linear=True)


# ----------------------------------------------------------------------------- the a-posteriori EHF

def test_a_posteriori_filter_keeps_the_promise_where_the_paper_filter_breaks_it():
    """The a-posteriori (central) EHF, "aehf", with the gain P H^T (H P H^T + R)^-1 on the
    filtered estimate: on the 2-state model at gamma = 0.23, where Eq. 15 holds at every
    step and the a-priori condition does not, the paper's predictor-form filter reaches
    J = 58.6 (test_finding_eq15_at_every_step_is_not_enough); the a-posteriori one stays
    below 1/gamma = 4.35, with its worst case realised by a run and unbeaten by the ascent."""
    wc = adversarial_disturbances(F, H, Q, R, P0, GAMMA_GAP, N, filter="aehf", starts=2,
                                  iterations=5)
    assert wc.estimate == "filtered"                # the estimate its promise is about
    assert wc.feasible and not wc.prior_ok
    assert wc.J_max < wc.bound
    assert wc.J_max == pytest.approx(4.26, abs=0.01)   # the independent check
    assert wc.J_realised == pytest.approx(wc.J_max, rel=1e-9)
    assert wc.ascent_max <= wc.J_max * (1 + 1e-9)


def test_a_posteriori_filter_on_the_scalar_step_that_breaks_the_filtered_estimate():
    """P0 = 1, R = 10, gamma = 0.99 (test_finding_filtered_estimate_has_no_guarantee): the
    paper's filtered estimate reaches 8.27 > 1/gamma; the a-posteriori gain 1/11 keeps
    ``J_max = (1 - K)^2 P0 + K^2 R = 100/121 + 10/121 = 0.909 < 1.0101``."""
    wc = adversarial_disturbances([[1.0]], [[1.0]], [[1.0]], [[10.0]], [[1.0]], 0.99, 1,
                                  filter="aehf", starts=1, iterations=3)
    assert wc.J_max == pytest.approx(110 / 121, rel=1e-10) and wc.J_max < wc.bound


def test_for_the_a_posteriori_filter_eq15_at_every_step_is_the_condition():
    """Random 1-3 state systems, at gammas up to just below the Eq. 15 limit of the whole
    run (beyond the a-priori limit where there is a gap): the a-posteriori filter's worst
    case is below 1/gamma wherever Eq. 15 held at every step; above the limit Eq. 15 fails."""
    worst, gaps = 0.0, 0
    for Fr, Hr, Qr, Rr, P0r, Sr, steps in random_systems(19, 40, (2, 8), 0.8):
        g_prior, g_eq15 = gamma_limits(Fr, Hr, Qr, Rr, P0r, steps, S_bar=Sr)
        gaps += g_eq15 > 1.05 * g_prior
        for g in (0.5 * g_eq15, 0.99 * g_eq15):
            wc = adversarial_disturbances(Fr, Hr, Qr, Rr, P0r, g, steps, S_bar=Sr,
                                          filter="aehf", starts=0)
            assert wc.feasible and wc.J_max < wc.bound
            worst = max(worst, wc.J_max / wc.bound)
        with pytest.raises(FilterError, match="Eq. 15 fails"):
            adversarial_disturbances(Fr, Hr, Qr, Rr, P0r, 1.01 * g_eq15, steps, S_bar=Sr,
                                     filter="aehf", starts=0)
    assert gaps >= 10 and worst > 0.9                 # the cases reach close to the bound
