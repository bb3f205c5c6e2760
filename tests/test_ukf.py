"""The unscented Kalman filter (ehf.filters.ukf): the Kalman filter on a linear model, missing rows,
the pendulum, angle residuals, run() against stepping by hand, input checks, the innovation
gate and CBERS-2 against the EKF."""

import dataclasses

import numpy as np
import pytest

from ehf.filters import extended as filters, ukf
from ehf.models import cbers2
from ehf.models.cbers2 import tuning
from ehf.runs import metrics
from ehf.models.examples import Linear, Pendulum
from ehf.filters.extended import EKF
from ehf.runs.pipeline import arrays
from ehf.core.recursion import FilterError, Parameters, State
from ehf.models.cbers2.simulate import simulate
from ehf.filters.ukf import UKF, SigmaWeights, angle_residual


def linear_problem(seed=1, N=200):
    """A stable 3-state, 2-measurement linear Gaussian model and a record from it."""
    rng = np.random.default_rng(seed)
    F = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    F *= 0.95 / np.abs(np.linalg.eigvals(F)).max()
    H = rng.normal(size=(2, 3))
    Q, R = 0.01 * np.eye(3), np.diag([0.1, 0.2])
    x, ys = rng.normal(size=3), []
    for _ in range(N):
        ys.append(H @ x + rng.multivariate_normal(np.zeros(2), R))
        x = F @ x + rng.multivariate_normal(np.zeros(3), Q)
    return Linear(F, H), rng.normal(size=3), np.eye(3), Q, R, np.array(ys)


def worst_difference(a, b, ys):
    worst = 0.0
    for y in ys:
        a.step(y)
        b.step(y)
        worst = max(worst, np.abs(a.x - b.x).max(), np.abs(a.P - b.P).max(),
                    np.abs(a.x_post - b.x_post).max(), np.abs(a.P_post - b.P_post).max())
    return worst


# ----------------------------------------------------------------------------- (1) linear = KF

@pytest.mark.parametrize("alpha, kappa", [(0.1, 0.0), (1.0, 0.0), (0.5, 1.0)])
def test_ukf_is_the_kalman_filter_on_a_linear_model(alpha, kappa):
    model, x0, P0, Q, R, ys = linear_problem()
    kf = EKF(model, x0, P0, Q, R, gate=np.inf)
    u = UKF(model, x0, P0, Q, R, alpha=alpha, kappa=kappa, gate=np.inf)
    worst = worst_difference(kf, u, ys)
    assert worst < 1e-10, worst
    assert u.k == kf.k == len(ys)


def test_default_alpha_is_the_kalman_filter_up_to_its_rounding():
    """alpha = 1e-3 weights the sigma points by 1 / (2 alpha^2 n) ~ 1.7e5, which multiplies
    the rounding of h(x +- c L) (~ 1e-16 |h|): the UKF equals the KF to ~1e-10, not 1e-15."""
    model, x0, P0, Q, R, ys = linear_problem()
    worst = worst_difference(EKF(model, x0, P0, Q, R, gate=np.inf),
                             UKF(model, x0, P0, Q, R, gate=np.inf), ys)
    assert worst < 1e-8, worst


def test_sigma_weights():
    W = SigmaWeights(3, alpha=0.5, beta=2.0, kappa=1.0)
    assert W.lam == pytest.approx(0.25 * 4 - 3)
    assert W.Wm.sum() == pytest.approx(1.0)
    assert W.Wc[0] == pytest.approx(W.Wm[0] + 1 - 0.25 + 2.0)
    assert W.c == pytest.approx(np.sqrt(3 + W.lam))
    L = np.linalg.cholesky(np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]]))
    d = W.offsets(L)
    assert d.shape == (7, 3)
    np.testing.assert_allclose(W.Wm @ d, 0.0, atol=1e-15)
    np.testing.assert_allclose(d.T @ (W.Wc[:, None] * d), L @ L.T, atol=1e-14)


# ----------------------------------------------------------------------------- (2) missing rows

def test_a_missing_row_is_the_model_without_that_row():
    model, x0, P0, Q, R, ys = linear_problem(seed=2, N=100)
    ys = ys.copy()
    ys[:, 1] = np.nan
    one_row = Linear(model.F_matrix, model.H_matrix[:1])
    full = UKF(model, x0, P0, Q, R, alpha=0.3)
    reduced = UKF(one_row, x0, P0, Q, R[:1, :1], alpha=0.3)
    worst = 0.0
    for y in ys:
        full.step(y)
        reduced.step(y[:1])
        worst = max(worst, np.abs(full.x - reduced.x).max(), np.abs(full.P - reduced.P).max(),
                    np.abs(full.x_post - reduced.x_post).max(),
                    np.abs(full.P_post - reduced.P_post).max())
        assert np.isnan(full.y_res[1]) and full.y_res[0] == pytest.approx(reduced.y_res[0])
    assert worst < 1e-12, worst


def test_a_step_without_measurements_only_predicts():
    model, x0, P0, Q, R, _ = linear_problem()
    u = UKF(model, x0, P0, Q, R, alpha=0.3)
    u.step([np.nan, np.nan])
    np.testing.assert_array_equal(u.x_post, x0)
    np.testing.assert_array_equal(u.P_post, P0)
    F = model.F_matrix
    np.testing.assert_allclose(u.x, F @ x0, atol=1e-14)
    np.testing.assert_allclose(u.P, F @ P0 @ F.T + Q, atol=1e-14)
    assert np.all(np.isnan(u.y_res)) and not u.rejected.any()


# ----------------------------------------------------------------------------- (3) pendulum

def test_pendulum_tracks_the_truth_and_is_not_the_ekf():
    p = Pendulum()
    truth, ys = p.simulate([1.0, 0.0], 400, 0.05, seed=3)
    args = (p, [0.6, 0.5], np.diag([0.25, 0.25]), 1e-6 * np.eye(2), [[0.05**2]])
    u, e = UKF(*args).run(ys), EKF(*args).run(ys)
    rmse = np.sqrt(np.mean((u.x[200:, 0] - truth[200:, 0]) ** 2))
    assert rmse < 0.05, rmse
    assert np.abs(u.x - e.x).max() > 1e-3          # the sigma points see the curvature
    assert np.all(np.isnan(u.eq15_min_eig)) and np.all(np.isnan(u.gamma_max))
    assert np.all(u.gamma_used == 0.0) and u.feasible.all()


# ----------------------------------------------------------------------------- (4) angles

def test_angle_residual_wraps():
    assert angle_residual(179.0, -179.0) == pytest.approx(-2.0)
    assert angle_residual(-179.0, 179.0) == pytest.approx(2.0)
    np.testing.assert_allclose(angle_residual([180.0, -180.0, 10.0, 540.0], [0.0, 0.0, 5.0, 0.0]),
                               [180.0, 180.0, 5.0, 180.0])


class Heading:
    """A constant heading (deg) measured as an angle wrapped to (-180, 180]."""

    def f(self, x):
        return x.copy()

    def h(self, x):
        return angle_residual(x, 0.0)


def test_angle_residual_lets_the_ukf_cross_180_degrees():
    rng = np.random.default_rng(4)
    ys = angle_residual(179.5 + rng.normal(0.0, 1.0, (200, 1)), 0.0)   # both sides of 180
    u = UKF(Heading(), [170.0], [[100.0]], [[0.0]], [[1.0]], alpha=0.5,
            residual=angle_residual, gate=np.inf)
    u.run(ys)
    assert abs(angle_residual(u.x[0], 179.5)) < 0.3


# ----------------------------------------------------------------------------- (5) run()

def test_run_with_substeps_and_q_scale_matches_stepping_by_hand():
    p = Pendulum()
    _, ys = p.simulate([0.8, 0.1], 60, 0.05, seed=5)
    ys[10:14] = np.nan
    rng = np.random.default_rng(5)
    q_scale = rng.uniform(0.5, 2.0, 60)
    substeps = np.ones(60, dtype=np.int64)
    substeps[[7, 30, 31]] = [3, 2, 4]
    gap_q = np.where(substeps > 1, 0.05**2, 0.0)
    Q_gap = np.diag([0.3, 0.0])
    args = (p, [0.5, 0.0], np.diag([0.2, 0.2]), 1e-5 * np.eye(2), [[0.05**2]])

    calls = []
    result, final = ukf.run(p, Parameters(Q=args[3], R=args[4]), State.initial(args[1], args[2]),
                            ys, None, None, q_scale, substeps, gap_q, Q_gap,
                            progress=lambda k, N: calls.append((k, N)), alpha=0.2)
    assert calls[-1] == (60, 60)

    hand = UKF(*args, alpha=0.2)
    for k, y in enumerate(ys):
        hand.step(y, q_scale=q_scale[k], Q_extra=gap_q[k] * Q_gap)
        np.testing.assert_array_equal(result.x[k], hand.x_post)
        np.testing.assert_array_equal(result.P_diag[k], np.diag(hand.P_post))
        np.testing.assert_array_equal(result.innovation[k], hand.y_res)
        for i in range(1, substeps[k]):
            hand.step([np.nan], q_scale=q_scale[k], Q_extra=(2 * i + 1) * gap_q[k] * Q_gap)
    np.testing.assert_array_equal(final.x, hand.x)
    np.testing.assert_array_equal(final.P, hand.P)
    assert final.k == hand.k == 60 + 2 + 1 + 3

    method = UKF(*args, alpha=0.2)
    again = method.run(ys, q_scale=q_scale, substeps=substeps, gap_q=gap_q, Q_gap=Q_gap)
    np.testing.assert_array_equal(again.x, result.x)
    np.testing.assert_array_equal(method.x, final.x)


# ----------------------------------------------------------------------------- (6) checks

def test_bad_inputs_raise_clear_value_errors():
    model, x0, P0, Q, R, ys = linear_problem(N=5)
    for alpha in (0.0, -1.0):
        with pytest.raises(ValueError, match="alpha must be > 0"):
            UKF(model, x0, P0, Q, R, alpha=alpha)
    with pytest.raises(ValueError, match="alpha has non-finite"):
        UKF(model, x0, P0, Q, R, alpha=np.nan)
    with pytest.raises(ValueError, match="n \\+ kappa > 0"):
        UKF(model, x0, P0, Q, R, kappa=-3.0)
    with pytest.raises(ValueError, match="x0 has 2 states but Q is \\(3, 3\\)"):
        UKF(model, x0[:2], P0[:2, :2], Q, R)
    with pytest.raises(ValueError, match="P0 must have shape \\(3, 3\\)"):
        UKF(model, x0, P0[:2, :2], Q, R)
    with pytest.raises(ValueError, match="R must be positive definite"):
        UKF(model, x0, P0, Q, -R)
    with pytest.raises(ValueError, match="gate must be > 0"):
        UKF(model, x0, P0, Q, R, gate=0.0)
    with pytest.raises(ValueError, match="residual must be a callable"):
        UKF(model, x0, P0, Q, R, residual="angle")
    u = UKF(model, x0, P0, Q, R)
    with pytest.raises(ValueError, match="step 0: y must have shape \\(2,\\)"):
        u.step([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="the model's h has shape \\(2,\\).*need \\(1,\\)"):
        UKF(model, x0, P0, Q, R[:1, :1]).step([0.5])
    with pytest.raises(ValueError, match="ys must have shape \\(N, 2\\)"):
        u.run(ys[:, :1])
    with pytest.raises(ValueError, match="one entry per step"):
        u.run(ys, f_args=[()] * 3)
    with pytest.raises(ValueError, match="q_scale, substeps and gap_q need one entry"):
        u.run(ys, q_scale=np.ones(2))
    with pytest.raises(ValueError, match="the UKF is a Kalman filter"):
        ukf.run(model, Parameters(Q=Q, R=R, hinf=True, gamma=0.1), State.initial(x0, P0), ys)
    assert u.k == 0


class Collapse:
    """Maps every state to the origin: with Q = 0 the predicted P is 0, not positive definite."""

    def f(self, x):
        return np.zeros_like(x)

    def h(self, x):
        return x[:1]


class Explode:
    def f(self, x):
        return x * np.inf

    def h(self, x):
        return x[:1]


def test_a_p_that_is_not_positive_definite_stops_naming_the_step():
    ys = np.zeros((5, 1))
    u = UKF(Collapse(), [1.0, 2.0], np.eye(2), np.zeros((2, 2)), [[1.0]])
    u.step(ys[0])
    with pytest.raises(FilterError, match="step 1: P is not positive definite") as info:
        u.step(ys[1])
    assert info.value.step == 1 and info.value.cause == "diverged"
    assert u.k == 1                                            # unchanged by the failed step

    with pytest.raises(FilterError, match="step 1") as info:
        ukf.run(Collapse(), Parameters(Q=np.zeros((2, 2)), R=[[1.0]]),
                State.initial([1.0, 2.0], np.eye(2)), ys)
    assert info.value.step == 1 and len(info.value.partial.x) == 1

    with pytest.raises(FilterError, match="step 0: non-finite") as info:
        UKF(Explode(), [1.0, 2.0], np.eye(2), np.eye(2), [[1.0]]).run(ys)
    assert info.value.partial is not None and len(info.value.partial.x) == 0


# ----------------------------------------------------------------------------- (7) gate

def test_the_gate_rejects_an_outlier_row():
    model, x0, P0, Q, R, ys = linear_problem(seed=6, N=100)
    bad = ys.copy()
    bad[60, 0] += 50.0 * np.sqrt(R[0, 0])
    gated = UKF(model, x0, P0, Q, R, alpha=0.3).run(bad)
    assert gated.rejected[60].tolist() == [True, False]
    assert gated.rejected.sum() == 1
    assert np.isnan(gated.innovation[60, 0]) and np.isfinite(gated.innovation[60, 1])

    missing = ys.copy()
    missing[60, 0] = np.nan
    skipped = UKF(model, x0, P0, Q, R, alpha=0.3).run(missing)
    np.testing.assert_allclose(gated.x, skipped.x, atol=1e-12)
    np.testing.assert_allclose(gated.P_diag, skipped.P_diag, atol=1e-12)

    off = UKF(model, x0, P0, Q, R, alpha=0.3, gate=np.inf).run(bad)
    assert not off.rejected.any()
    assert np.abs(off.x[60] - gated.x[60]).max() > 1.0


def test_the_gate_uses_the_innovation_covariance():
    """A residual of 5 sqrt(R) passes a 3-sigma gate when P makes S = H P H^T + R large."""
    model = Linear(np.eye(1), np.eye(1))
    u = UKF(model, [0.0], [[24.0]], [[0.0]], [[1.0]], gate=3.0)   # S = 25, sqrt(S) = 5
    u.step([14.0])
    assert not u.rejected[0]
    u = UKF(model, [0.0], [[24.0]], [[0.0]], [[1.0]], gate=3.0)
    u.step([16.0])
    assert u.rejected[0] and np.isnan(u.y_res[0])


# ----------------------------------------------------------------------------- (8) CBERS-2

def test_cbers2_ukf_is_within_20_percent_of_the_ekf(capsys):
    rec = arrays(simulate(duration=1800.0))
    P0, Q, R = tuning.default_tuning(0.5)
    parameters, state = Parameters(Q=Q, R=R), State.initial(tuning.PAPER["x0"], P0)
    plan = dict(f_args=list(zip(rec.u, rec.dt)), h_args=[(s,) for s in rec.s],
                q_scale=rec.q_scale, substeps=rec.substeps,
                gap_q=np.where(rec.substeps > 1, rec.dt**2, 0.0), Q_gap=tuning.gap_rate_weight())
    model = cbers2.model()
    ekf, _ = filters.run(model, parameters, state, rec.y, **plan)
    u, _ = ukf.run(model, parameters, state, rec.y, **plan)
    e_rmse = metrics.error_metrics(rec.t, ekf.x, ekf.P_diag, rec.truth)
    u_rmse = metrics.error_metrics(rec.t, u.x, u.P_diag, rec.truth)
    ratio = u_rmse.rmse / e_rmse.rmse
    with capsys.disabled():
        print("\nCBERS-2, 1800 s, RMSE over the second half (deg, deg/h)")
        print(e_rmse[["state", "unit"]].assign(ekf=e_rmse.rmse, ukf=u_rmse.rmse, ratio=ratio)
              .to_string(index=False))
    assert np.all(np.abs(ratio - 1.0) < 0.2), ratio.tolist()


# ----------------------------------------------------------------------------- the harness

def test_ukf_runs_in_the_main_job_beside_the_ekf(tmp_path):
    """compare and the CLI take "ukf"; on the shipped record its RMSE is within 5 % of the
    EKF's in every state (the CBERS-2 model is nearly linear over one step)."""
    from ehf import data
    from ehf.runs import pipeline
    from ehf.apps.cli import main
    record = data.load(data.shipped())
    _, metrics, results = pipeline.compare(record, filters=("ekf", "ukf"))
    rmse = metrics.pivot(index="filter", columns="state", values="rmse")
    assert np.all(np.abs(rmse.loc["ukf"] / rmse.loc["ekf"] - 1) < 0.05), rmse
    assert (metrics["status"] == "ok").all() and np.isnan(results["ukf"].gamma_max).all()
    assert main(["compare", "--filters", "ekf,ukf", "--no-figures", "--quiet",
                 "--out", str(tmp_path / "out")]) == 0


# ----------------------------------------------------------------------------- engines

def _engine_runs(a, options):
    from ehf.runs import pipeline
    return {e: pipeline.run_arrays(a, "ukf", options, engine=e) for e in ("numpy", "numba")}


def _assert_engines_agree(runs):
    r_np, r_nb = runs["numpy"], runs["numba"]
    for f in ("x", "P_diag", "x_prior", "innovation"):
        np.testing.assert_allclose(getattr(r_nb, f), getattr(r_np, f), rtol=1e-12, atol=1e-12,
                                   equal_nan=True, err_msg=f)
    np.testing.assert_array_equal(r_nb.rejected, r_np.rejected)


@pytest.mark.slow
def test_engines_agree_on_the_shipped_record():
    """The compiled loop runs the same functions (same Cholesky loops): measured identical
    to the last bit on the shipped record (8141 of its 12061 rows have a missing entry).
    Slow: about 5 s of the numpy engine, plus the compile (~20 s) when it is not cached."""
    from ehf import data
    from ehf.runs.options import Options
    a = arrays(data.load(data.shipped()))
    assert np.isnan(a.y).any(axis=1).sum() > 1000
    _assert_engines_agree(_engine_runs(a, Options()))


def test_engines_agree_with_gaps_missing_rows_and_rejections():
    """A record with a bridged gap (substeps > 1), rows and whole steps missing, outliers
    the gate rejects, and the printed model variants."""
    from ehf.models.cbers2 import simulate as sim
    from ehf.runs.options import Options
    rec = simulate(sim.STRESS, duration=300)
    a = arrays(rec)
    y = a.y.copy()
    y[40:60] = np.nan                             # 20 steps without any measurement
    y[100:110, 2] = np.nan                        # one row missing (the DSS are out of view)
    y[130, 2] += 5.0                              # outliers for the gate
    y[200, 3] -= 5.0
    substeps = a.substeps.copy()
    substeps[150] = 4                             # a bridged gap
    a = dataclasses.replace(a, y=y, substeps=substeps)
    for options in (Options(), Options(dss="printed", kinematics="printed")):
        runs = _engine_runs(a, options)
        assert runs["numpy"].rejected[130, 2] and runs["numpy"].rejected[200, 3]
        _assert_engines_agree(runs)


def test_the_compiled_engine_refuses_other_models_and_reports_divergence():
    model, x0, P0, Q, R, ys = linear_problem(N=5)
    with pytest.raises(ValueError, match="CBERS-2"):
        ukf.run(model, Parameters(Q=Q, R=R), State.initial(x0, P0), ys, engine="numba")
    with pytest.raises(ValueError, match="engine"):
        ukf.run(model, Parameters(Q=Q, R=R), State.initial(x0, P0), ys, engine="fortran")
    rec = arrays(simulate(duration=20.0))
    P0, Q, R = tuning.default_tuning(0.5)
    u = rec.u.copy()
    u[10] = 1e300                                 # the state overflows at step 10
    plan = dict(f_args=list(zip(u, rec.dt)), h_args=[(s,) for s in rec.s])
    errors = {}
    for engine in ("numpy", "numba"):
        with pytest.raises(FilterError) as exc:
            ukf.run(cbers2.model(), Parameters(Q=Q, R=R), State.initial(tuning.PAPER["x0"], P0),
                    rec.y, engine=engine, **plan)
        errors[engine] = (str(exc.value), exc.value.partial.x)
    assert errors["numpy"][0] == errors["numba"][0] and "step 10" in errors["numpy"][0]
    assert len(errors["numpy"][1]) == 10
    np.testing.assert_array_equal(errors["numpy"][1], errors["numba"][1])
