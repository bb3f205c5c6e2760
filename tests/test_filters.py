"""The filters of Eqs. 10-15: EKF equivalence, Simon's linear H-infinity filter,
a textbook nonlinear model, Eq. 15 policies and input checks."""

import numpy as np
import pytest

from ehf.models import cbers2
from ehf.models.examples import Linear, Pendulum
from ehf.filters.extended import EHF, EKF, SOEHF, FilterError
from ehf.runs.pipeline import arrays
from ehf.models.cbers2.tuning import default_tuning
from ehf.models.cbers2.simulate import simulate

X0 = np.array([0.0, 0.0, 0.0, 5.76, 4.64, 2.68])


@pytest.fixture(scope="module")
def record():
    """A 30-minute CBERS-2-like record: DSS passes, DSS gaps and an eclipse edge."""
    return arrays(simulate(duration=1800.0))


def test_ekf_equals_textbook_ekf_over_a_whole_run(record):
    """gamma = 0, Pbar = 0: Eqs. 10-12 reduce to K = P H^T (H P H^T + R)^-1."""
    m = cbers2.model()
    P0, Q, R = default_tuning(0.5)
    filt = EKF(m, X0, P0, Q, R)
    x, P = X0.copy(), P0.copy()
    worst_x = worst_P = 0.0
    for y, u, s, dt in zip(record.y, record.u, record.s, record.dt):
        # Textbook one-step-predictor EKF, written out independently.
        rows = np.isfinite(y)
        H = m.H(x, s)[rows]
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R[np.ix_(rows, rows)])
        resid = y[rows] - m.h(x, s)[rows]
        x_post = x + K @ resid
        F = m.F(x, u, dt)
        x = m.f(x, u, dt) + F @ K @ resid
        P = F @ (np.eye(6) - K @ H) @ P @ F.T + Q

        filt.step(y, (u, dt), (s,))
        worst_x = max(worst_x, np.abs(filt.x - x).max(), np.abs(filt.x_post - x_post).max())
        worst_P = max(worst_P, np.abs(filt.P - P).max())
    assert worst_x < 1e-10 and worst_P < 1e-10, (worst_x, worst_P)
    assert filt.k == len(record.t)


def simon_linear_hinf(F, H, Q, R, S_bar, gamma, P0, x0, ys):
    """Simon (2006), Eq. 11.89: the discrete-time H-infinity filter, predictor form."""
    x, P, n = x0.copy(), P0.copy(), len(x0)
    Rinv = np.linalg.inv(R)
    out = []
    for y in ys:
        Minv = np.linalg.inv(np.eye(n) - gamma * S_bar @ P + H.T @ Rinv @ H @ P)
        K = P @ Minv @ H.T @ Rinv
        x = F @ x + F @ K @ (y - H @ x)
        P = F @ P @ Minv @ F.T + Q
        out.append((x, P))
    return out


def test_first_order_ehf_equals_simon_linear_hinf_on_a_linear_model():
    rng = np.random.default_rng(3)
    F = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.98]])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Q, R = np.diag([1e-3, 1e-3, 1e-2]), np.diag([0.1, 0.2])
    S_bar, gamma = np.diag([1.0, 0.5, 1.0]), 0.2
    P0, x0 = np.eye(3), np.array([1.0, -1.0, 0.5])
    ys = rng.normal(size=(200, 2))
    ref = simon_linear_hinf(F, H, Q, R, S_bar, gamma, P0, x0, ys)
    # Simon's filter has no innovation gate (and these ys are not the model's: some are gated).
    filt = EHF(Linear(F, H), x0, P0, Q, R, gamma=gamma, S_bar=S_bar, infeasible="raise",
               gate=np.inf)
    for y, (x_ref, P_ref) in zip(ys, ref):
        filt.step(y)
        np.testing.assert_allclose(filt.x, x_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(filt.P, P_ref, rtol=1e-10, atol=1e-12)
    assert filt.feasible


def pendulum_filters(**kw):
    model = Pendulum()
    truth, ys = model.simulate([0.8, 0.0], 400, r=0.05, seed=4)
    args = dict(x0=[0.3, 0.5], P0=np.diag([0.5, 1.0]), Q=np.diag([1e-5, 1e-4]),
                R=np.array([[0.05**2]]), gamma=0.05)
    ehf = EHF(model, **args)
    soehf = SOEHF(model, eta=0.9, xi=1.3, lambda0=0.1, **args, **kw)
    return truth, ys, ehf.run(ys), soehf.run(ys), soehf


def test_soehf_second_order_terms_act_on_a_textbook_nonlinear_model():
    truth, ys, first, second, soehf = pendulum_filters()
    assert np.abs(soehf.Pbar).max() > 0                      # Eq. 14 built a non-zero Pbar
    assert np.abs(second.x - first.x).max() > 1e-4           # and it changed the estimate
    for res in (first, second):                              # both still track the pendulum
        assert np.sqrt(np.mean((res.x[200:, 0] - truth[200:, 0]) ** 2)) < 0.05
        assert res.feasible.all()


def test_soehf_with_G_identity_differs_from_G_M():
    *_, with_M, _ = pendulum_filters()
    *_, with_I, _ = pendulum_filters(G="I")
    assert np.abs(with_M.x - with_I.x).max() > 1e-6


def test_ekf_is_soehf_with_gamma_zero_and_no_second_order():
    """The three classes share one recursion: SOEHF(gamma=0, Pbar=0, eta=1) is the EKF."""
    model = Pendulum()
    _, ys = model.simulate([0.8, 0.0], 100, r=0.05)
    args = dict(x0=[0.3, 0.5], P0=np.diag([0.5, 1.0]), Q=np.diag([1e-5, 1e-4]),
                R=np.array([[0.05**2]]))
    ekf_filter = EKF(model, **args)
    ekf = ekf_filter.run(ys)
    # lambda0 = 0 and eta = 1 keep Pbar at zero, so no second-order term ever acts.
    soehf = SOEHF(model, gamma=0.0, eta=1.0, lambda0=0.0, **args).run(ys)
    np.testing.assert_allclose(soehf.x, ekf.x, rtol=0, atol=1e-12)
    # The EKF rung does no Eq. 15 work at all; the SOEHF reports it at every step.
    assert np.isnan(ekf.gamma_max).all() and np.isnan(ekf.eq15_min_eig).all()
    assert ekf.feasible.all() and (ekf.gamma_used == 0).all()
    assert np.isfinite(soehf.gamma_max).all()
    assert not ekf_filter.parameters.hinf


def test_missing_measurements_use_the_available_rows(record):
    """A NaN row is skipped: the step equals a step with that row removed from the model."""
    m = cbers2.model()
    P0, Q, R = default_tuning(0.5)
    k = int(np.flatnonzero(np.isnan(record.y[:, 0]))[0])
    y, u, s, dt = record.y[k], record.u[k], record.s[k], record.dt[k]
    full = EKF(m, X0, P0, Q, R)
    full.step(y, (u, dt), (s,))
    rows = np.isfinite(y)
    H = m.H(X0, s)[rows]
    K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + R[np.ix_(rows, rows)])
    resid = y[rows] - m.h(X0, s)[rows]
    np.testing.assert_allclose(full.x_post, X0 + K @ resid, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(full.P_post, (np.eye(6) - K @ H) @ P0, rtol=1e-10, atol=1e-14)
    assert np.isnan(full.y_res[0]) and np.isfinite(full.y_res[2])
    none = EKF(m, X0, P0, Q, R)
    none.step(np.full(4, np.nan), (u, dt), (s,))           # no measurement at all: pure prediction
    np.testing.assert_allclose(none.x, m.f(X0, u, dt), rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- Eq. 15

def blind_scalar(**kw):
    """A scalar random walk with its only measurement missing: Eq. 15 is 1/P - gamma."""
    return EHF(Linear(np.eye(1), np.eye(1)), [0.0], [[10.0]], [[0.0]], [[1.0]], gamma=1.0, **kw)


def test_eq15_raise_policy_names_step_and_eigenvalue():
    filt = blind_scalar(infeasible="raise")
    with pytest.raises(FilterError, match=r"Eq. 15 fails at step 0: .* is -0.9") as info:
        filt.step([np.nan])
    assert info.value.step == 0


def test_eq15_bound_policy_uses_a_feasible_gamma_and_flags_the_step():
    filt = blind_scalar(infeasible="bound", margin=0.5)
    filt.step([np.nan])
    assert not filt.feasible
    assert filt.gamma_max == pytest.approx(0.1)              # 1 / lambda_max(P) with no data
    assert filt.gamma_used == pytest.approx(0.05)
    assert filt.P[0, 0] == pytest.approx(1 / (0.1 - 0.05))  # (P^-1 - gamma_used)^-1
    assert filt.eq15_min_eig == pytest.approx(-0.9)


def test_eq15_holds_and_is_reported_when_gamma_is_small():
    filt = EHF(Linear(np.eye(1), np.eye(1)), [0.0], [[10.0]], [[0.0]], [[1.0]], gamma=0.01)
    filt.step([np.nan])
    assert filt.feasible and filt.gamma_used == 0.01
    assert filt.eq15_min_eig == pytest.approx(0.1 - 0.01)


def test_a_diverging_filter_stops_with_an_error_naming_the_step():
    """A model that blows up gives a FilterError at the step, never a silent NaN."""
    model = Linear(np.array([[1e80]]), np.eye(1))
    filt = EHF(model, [1.0], [[1.0]], [[1.0]], [[1.0]], gamma=0.0)
    with pytest.raises(FilterError, match="step") as info:
        filt.run(np.full((10, 1), np.nan))
    assert 0 < info.value.step < 10


# ----------------------------------------------------------------------------- bad input

GOOD = dict(x0=[0.0, 0.0], P0=np.eye(2), Q=np.eye(2) * 1e-3, R=np.eye(1), gamma=0.1)


@pytest.mark.parametrize("change,match", [
    ({"gamma": -0.1}, "gamma must be >= 0"),
    ({"eta": 0.0}, "eta must satisfy"),
    ({"eta": 1.5}, "eta must satisfy"),
    ({"xi": 0.0}, "xi must be > 0"),
    ({"xi": -1.0}, "xi must be > 0"),
    ({"P0": [[1.0, 0.2], [0.0, 1.0]]}, "P0 must be symmetric"),
    ({"P0": [[1.0, 0.0], [0.0, -1.0]]}, "P0 must be positive definite"),
    ({"Q": [[1.0, 0.0], [0.0, -1.0]]}, "Q must be positive semidefinite"),
    ({"Q": [[1.0, 0.5], [0.0, 1.0]]}, "Q must be symmetric"),
    ({"R": [[0.0]]}, "R must be positive definite"),
    ({"R": [1.0]}, "R must be a square matrix"),
    ({"P0": np.eye(3)}, r"P0 must have shape \(2, 2\)"),
    ({"x0": [[0.0, 0.0]]}, "x0 must be a 1-D array"),
    ({"x0": [0.0, np.nan]}, "x0 has non-finite entries"),
    ({"P0": [[np.inf, 0.0], [0.0, 1.0]]}, "P0 has non-finite entries"),
    ({"gamma": np.nan}, "gamma has non-finite entries"),
    ({"lambda0": [0.1, 0.1, 0.1]}, "lambda0 must be a scalar or have shape"),
    ({"G": "K"}, "G must be"),
    ({"infeasible": "ignore"}, "infeasible must be one of"),
    ({"margin": 1.0}, "margin must satisfy"),
    ({"S_bar": -np.eye(2)}, "S_bar must be positive semidefinite"),
])
def test_bad_parameters_raise_before_any_computation(change, match):
    with pytest.raises(ValueError, match=match):
        SOEHF(Pendulum(), **dict(GOOD, **change))


def test_bad_run_inputs_raise():
    filt = SOEHF(Pendulum(), **GOOD)
    with pytest.raises(ValueError, match="ys must have shape"):
        filt.run(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="y has infinite entries"):
        filt.step([np.inf])
    with pytest.raises(ValueError, match=r"y must have shape \(1,\)"):
        filt.step([0.0, 1.0])
    m = cbers2.model()
    P0, Q, R = default_tuning(0.5)
    cb = EKF(m, X0, P0, Q, R)
    u = [0.0, np.nan, 0.0]
    with pytest.raises(ValueError, match=r"f_args\[1\] has non-finite entries"):
        cb.run(np.zeros((2, 4)), f_args=[([0.0, 0.0, 0.0], 0.5), (u, 0.5)],
               h_args=[([0.0, 0.0, -1.0],)] * 2)
    with pytest.raises(ValueError, match="one entry per step"):
        cb.run(np.zeros((2, 4)), f_args=[([0.0, 0.0, 0.0], 0.5)], h_args=[([0.0, 0.0, -1.0],)] * 2)
    assert cb.k == 0                                          # nothing was computed


def test_a_step_that_fails_leaves_the_filter_as_it_was():
    filt = blind_scalar(infeasible="raise")
    before = filt.state
    with pytest.raises(FilterError):
        filt.step([np.nan])
    assert filt.state is before and filt.k == 0
    with pytest.raises(ValueError, match="read-only"):     # and the state cannot be edited
        filt.state.P[0, 0] = 1.0


# ----------------------------------------------------------------------------- the gate

def test_innovation_gate_rejects_an_outlier_row_and_only_that_row():
    """A residual beyond gate * sqrt((H P H^T + R)_ii) is dropped from that step, flagged,
    and the step equals one with that row missing."""
    model = Linear(np.eye(2), np.eye(2))
    args = dict(x0=[0.0, 0.0], P0=np.eye(2), Q=np.eye(2) * 1e-3, R=np.eye(2))
    gated = EKF(model, **args)                        # default gate: 6 predicted sigmas
    gated.step([100.0, 0.5])                          # sqrt(1 + 1) * 6 = 8.5 < 100
    assert gated.rejected.tolist() == [True, False]
    missing = EKF(model, **args)
    missing.step([np.nan, 0.5])
    np.testing.assert_array_equal(gated.x, missing.x)
    assert np.isnan(gated.y_res[0]) and gated.y_res[1] == 0.5
    ungated = EKF(model, **args, gate=np.inf)
    ungated.step([100.0, 0.5])
    assert not ungated.rejected.any() and ungated.x[0] > 40


def test_gate_keeps_a_residual_just_inside_and_rejects_one_just_outside():
    model = Linear(np.eye(1), np.eye(1))
    limit = 3.0 * np.sqrt(1.0 + 1.0)                  # P0 = R = 1, gate = 3
    inside, outside = (EKF(model, [0.0], [[1.0]], [[0.0]], [[1.0]], gate=3.0) for _ in range(2))
    inside.step([0.999 * limit])
    outside.step([1.001 * limit])
    assert not inside.rejected[0] and outside.rejected[0]


@pytest.mark.parametrize("gate,match", [(0.0, "gate must be > 0"), (-1.0, "gate must be > 0"),
                                        ("wide", "gate must be a number")])
def test_bad_gates_are_refused(gate, match):
    with pytest.raises(ValueError, match=match):
        EKF(Pendulum(), [0.0, 0.0], np.eye(2), np.eye(2), np.eye(1), gate=gate)


# ----------------------------------------------------------------------------- Eq. 15 policies

@pytest.mark.parametrize("policy", ["guard", "ekf"])
def test_policies_that_fall_back_run_an_ekf_step(policy):
    """On the blind scalar walk (1/P = 0.1 < gamma), guard and ekf run the EKF step."""
    filt = blind_scalar(infeasible=policy)
    ekf = EKF(Linear(np.eye(1), np.eye(1)), [0.0], [[10.0]], [[0.0]], [[1.0]])
    filt.step([np.nan])
    ekf.step([np.nan])
    assert filt.gamma_used == 0.0 and not filt.feasible
    np.testing.assert_array_equal(filt.P, ekf.P)


def test_guard_keeps_gamma_while_the_a_priori_condition_has_its_margin():
    """With no measurement and P = 10 the a-priori limit is 1/10; the guard runs gamma only
    while gamma (1 + 1/GUARD) stays below it, and an EKF step just above that."""
    from ehf.core.recursion import GUARD
    model = Linear(np.eye(1), np.eye(1))
    below = EHF(model, [0.0], [[10.0]], [[0.0]], [[1.0]], gamma=0.1 / (1 + 1 / GUARD) * 0.999,
                infeasible="guard")
    above = EHF(model, [0.0], [[10.0]], [[0.0]], [[1.0]], gamma=0.1 / (1 + 1 / GUARD) * 1.001,
                infeasible="guard")
    below.step([np.nan])
    above.step([np.nan])
    assert below.gamma_used == below.parameters.gamma and above.gamma_used == 0.0
    assert below.feasible and above.feasible               # Eq. 15 holds for both
