"""The primer's computations (ehf/apps/teaching.py): each checked against what it claims to show."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from ehf import data
from ehf.apps import teaching as T
from ehf.runs.options import Options
from ehf.models.examples import Linear, Pendulum
from ehf.filters.extended import EHF
from ehf.core.recursion import FilterError


def test_scalar_game_next_estimate_is_the_package_ehf_and_the_minimax_of_the_two_step_cost():
    p, r, s, y = 2.0, 0.5, 1.0, 1.3
    model = Linear(np.eye(1), np.eye(1))
    for gamma in (0.1, 0.3, 0.45, 1.2, 2.4):   # a-priori limit 1/(p s) = 0.5, Eq. 15 limit 2.5
        g = T.scalar_game(p, r, gamma, s, 0.0, y)
        assert g["prior"] == pytest.approx(1 / p - gamma * s)
        assert g["eq15"] == pytest.approx(1 / p + 1 / r - gamma * s)
        f = EHF(model, [0.0], [[p]], [[0.0]], [[r]], gamma=gamma, S_bar=[[s]],
                infeasible="raise", gate=np.inf)
        f.step(np.array([y]))
        assert f.x[0] == pytest.approx(g["xhat"], rel=1e-12)
        assert g["xhat"] != pytest.approx(g["kalman"], rel=1e-3)     # it moves with gamma
        if 1 / p + 1 / r - 2 * gamma * s > 0:          # the a-priori condition at step 1
            grid = np.linspace(-5, 10, 150001)
            worst = T.two_step_worst(grid, p, r, gamma, s, 0.0, y)
            assert grid[np.argmin(worst)] == pytest.approx(g["xhat"], abs=2e-4)
            # the worst case is the maximum over the true state of the payoff
            x = np.linspace(-60, 60, 240001)
            payoff = (gamma * s * x ** 2 + gamma * s * (x - 0.7) ** 2 - x ** 2 / p
                      - (y - x) ** 2 / r)
            assert payoff.max() == pytest.approx(float(T.two_step_worst(0.7, p, r, gamma, s,
                                                                        0.0, y)), abs=1e-5)
    beyond = T.scalar_game(p, r, 2.6, s, 0.0, y)
    assert beyond["eq15"] < 0 and np.isnan(beyond["xhat"])
    assert T.scalar_game(p, r, 0.0)["gamma_eq15"] == pytest.approx(2.5)
    assert T.scalar_game(p, r, 0.0)["gamma_prior"] == pytest.approx(0.5)


def test_scalar_game_promise_needs_the_a_priori_condition_not_eq15():
    """The primer's slider at p = r = s = 1: Eq. 15 holds below gamma = 2, the promise only
    below gamma = 1, because the k = 0 term alone gives J_max = p s = 1."""
    t = T.scalar_game_table([0.5, 1.5, 1.9, 2.5]).set_index("gamma")
    assert t.loc[1.5, "xhat1_package"] == pytest.approx(2.0, rel=1e-12)
    for g in (1.5, 1.9):
        assert t.loc[g, "eq15"] > 0 and t.loc[g, "a_priori"] < 0
        assert t.loc[g, "J_max"] == pytest.approx(1.0, rel=1e-9) and t.loc[g, "J_max"] > t.loc[g, "bound"]
    assert t.loc[0.5, "J_max"] < t.loc[0.5, "bound"]
    assert np.isnan(t.loc[2.5, "xhat1_package"]) and np.isnan(t.loc[2.5, "J_max"])
    np.testing.assert_allclose(t["xhat1"].dropna(), t["xhat1_package"].dropna(), rtol=1e-12)


@pytest.mark.parametrize("gamma", [0.0, 0.05, 0.095, 0.13, 0.27])
def test_information_form_predicts_the_step_at_which_the_filter_stops(gamma):
    run = T.information_run(gamma)
    assert run["predicted_failure"] == run["observed_failure"] == run["exact_failure"]
    assert run["exact_smallest"] != 0              # off the edge: rounding cannot decide it
    n = len(run["observed"])
    assert np.abs(run["observed"] - run["predicted"][:n]).max() < 1e-10
    if gamma in (0.0, 0.05, 0.095):
        assert run["observed_failure"] is None


def test_on_the_edge_exact_and_float_predictions_can_differ():
    """gamma = 0.1, 0.2, 0.3 put the information exactly on 0 (the primer's exercise)."""
    assert [T.information_run(g)["exact_failure"] for g in (0.1, 0.2, 0.3)] == [59, 29, 19]
    assert all(T.information_run(g)["exact_smallest"] == 0 for g in (0.1, 0.2, 0.3))


def test_teaching_step_is_the_package_step():
    """The primer's 15-line numpy EHF step against ehf.filters on the pendulum (curved f, h)."""
    pend = Pendulum()
    rng = np.random.default_rng(3)
    Q, R, S = np.diag([1e-4, 4e-4]), np.array([[0.01]]), np.diag([1.0, 0.5])
    for gamma in (0.0, 0.5, 3.0):
        x, P = np.array([0.4, -0.2]), np.array([[0.09, 0.01], [0.01, 0.04]])
        f = EHF(pend, x, P, Q, R, gamma=gamma, S_bar=S, infeasible="raise", gate=np.inf)
        for k in range(20):
            y = np.array([np.sin(0.3 + 0.1 * k) + rng.normal(0, 0.1)])
            x_next, P_next, x_post, prior_ok = T.ehf_step(
                x, P, y, pend.f(x), pend.F(x), pend.h(x), pend.H(x), Q, R, gamma, S)
            f.step(y)
            np.testing.assert_allclose(x_next, f.x, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(P_next, f.P, rtol=1e-10, atol=1e-14)
            np.testing.assert_allclose(x_post, f.x_post, rtol=1e-10, atol=1e-12)
            assert prior_ok == (np.linalg.eigvalsh(np.linalg.inv(P) - gamma * S).min() > 0)
            x, P = x_next, P_next
    # where Eq. 15 fails both refuse the step
    x, P = np.array([0.4, -0.2]), np.array([[0.09, 0.01], [0.01, 0.04]])
    f = EHF(pend, x, P, Q, R, gamma=200.0, S_bar=S, infeasible="raise", gate=np.inf)
    with pytest.raises(FilterError):
        f.step(np.array([0.4]))
    with pytest.raises(ValueError, match="Eq. 15 fails"):
        T.ehf_step(x, P, np.array([0.4]), pend.f(x), pend.F(x), pend.h(x), pend.H(x), Q, R,
                   200.0, S)


def test_weakest_direction_before_the_sun_is_roll_bias_with_yaw():
    """Before the DSS see the sun the least-informed direction is the roll-axis bias moving
    with yaw, delta psi = delta eps_x / (3600 omega0), and yaw's own P has fallen."""
    from ehf.models.cbers2 import OMEGA0
    record = data.load(data.shipped("default")).iloc[:2801]
    t = T.weakest_direction(record, Options(), [0, 500, 1500, 2800])
    assert t.loc[0, "min_eig"] == pytest.approx(4.0)            # 1/P0 = 1/0.5^2
    for k in (1500, 2800):
        assert 3.97 < t.loc[k, "min_eig"] < 4.0
        assert abs(t.loc[k, "eps_x"]) > 0.95 and 0.2 < abs(t.loc[k, "psi"]) < 0.3
        assert t.loc[k, "psi"] / t.loc[k, "eps_x"] == pytest.approx(1 / (3600 * OMEGA0), rel=0.05)
    assert t.loc[500, "P_psi"] < 0.1 * t.loc[0, "P_psi"]


def test_larger_gamma_recovers_faster_and_lets_more_noise_through():
    t = T.step_response([0.0, 0.5, 0.9, 0.99])
    assert np.all(np.diff(t["recovery_steps"]) < 0)
    assert np.all(np.diff(t["noise_std"]) > 0)
    # gamma = 0 is the Kalman filter: its steady P solves the scalar Riccati equation
    q, r = 1e-3, 1.0
    P = t["steady_P"].iloc[0]
    assert P == pytest.approx(P * r / (P + r) + q, rel=1e-10)


def test_worst_case_energy_ratio_stays_below_the_bound():
    t = T.energy_ratios([0.0, 0.5, 0.9], N=15, seeds=range(2))
    h = t[t["gamma"] > 0]
    assert np.all(h["worst"] < h["bound"])
    assert np.all(t["gaussian_median"] < t["worst"])


def test_gamma_limits_scale_with_the_square_of_the_units():
    limits = T.angle_bias_limits()
    deg = limits.loc[("deg, deg/h", "angle only"), "gamma_prior"]
    rad = limits.loc[("rad, rad/s", "angle only"), "gamma_prior"]
    assert rad / deg == pytest.approx((180 / np.pi) ** 2, rel=1e-6)


def test_sun_sensor_windows_of_the_shipped_record():
    windows = T.sensor_windows(data.load(data.shipped("default")))
    names = [w[0] for w in windows]
    assert names == ["dss1", "dss2"]          # one window each, as the primer says
    for _, start, end in windows:
        assert 23 < start < 27 and 57 < end < 62


def test_eq15_along_run_stops_where_the_per_step_limit_meets_gamma():
    record = data.load(data.shipped("default")).iloc[:2800]
    table = T.eq15_along_run(record, Options(), 0.0015, stop_ok=True)
    k = table.attrs["stopped"]
    assert k is not None
    assert table.gamma_max[k] < 0.0015 <= table.gamma_max[k - 1]
    assert table.gamma_max[k + 1:].isna().all()
    with pytest.raises(FilterError):
        T.eq15_along_run(record, Options(), 0.0015)


def test_second_order_terms_start_at_zero_and_are_finite():
    record = data.load(data.shipped("default")).iloc[2950:3150]
    sizes = T.second_order_sizes(record, Options())
    assert len(sizes) == 200
    present = record[["dss1", "dss2"]].notna().to_numpy()
    terms = sizes[["h_pbar_dss1", "h_pbar_dss2"]].to_numpy()
    assert np.array_equal(np.isfinite(terms), present)     # a term only where its DSS measures
    assert present[0, 0] and sizes.h_pbar_dss1.iloc[0] == 0.0   # Pbar_0 = 0
    assert sizes.f_pbar_max.iloc[0] == 0.0


def test_second_order_prediction_of_a_gaussian_through_sin():
    g = T.gaussian_through(1.0, 0.5)
    assert abs(g["second"] - g["mean"]) < abs(g["first"] - g["mean"]) / 5


def test_the_step_shown_carries_its_equation_numbers():
    core = T.step_core()
    for eq in ("(10)", "(11)", "(12)", "(13)", "(14)", "(15)"):
        assert eq in core


@pytest.mark.parametrize("figure", [
    lambda: T.plot_scalar_game(1.5), lambda: T.plot_scalar_game(2.5), lambda: T.plot_scalar_game(0.5),
    lambda: T.plot_information(0.1), lambda: T.plot_gaussian_through(),
    lambda: T.plot_step_response([0.0, 0.9], N=120, k_step=40)])
def test_figures_have_labelled_axes_and_a_footer(figure):
    fig = figure()
    assert fig._supxlabel is not None and "primer" in fig._supxlabel.get_text()
    for ax in fig.axes:
        assert ax.get_xlabel() and ax.get_ylabel()
    matplotlib.pyplot.close(fig)


def test_slider_view_has_only_the_sliders_given():
    import ipywidgets as w
    view = T.interactive(T.plot_information, gamma=w.FloatSlider(value=0.1, min=0.0, max=0.3))
    sliders = [c for c in view.children if isinstance(c, w.FloatSlider)]
    assert [s.description for s in sliders] == ["gamma"]
    matplotlib.pyplot.close("all")


def test_exercise_checks_say_right_and_wrong():
    """The primer's check cells must be able to fail: a wrong answer is called wrong."""
    assert "no answer yet" in T.check_answer("x", None, 5.0)
    assert "is right" in T.check_answer("x", 5.0, 5.0)
    assert "is not right" in T.check_answer("x", 4.0, 5.0)
    right_P1 = lambda p, r, q, gamma, s: 1 / (1 / p + 1 / r - gamma * s) + q
    right_K = lambda p, r, gamma, s: (1 / r) / (1 / p + 1 / r - gamma * s)
    kalman_K = lambda p, r, gamma, s: p / (p + r)
    assert T.check_scalar_step(right_P1, right_K) == "your formulas match T.ehf_step in 20 of 20 cases"
    assert T.check_scalar_step(right_P1, kalman_K).startswith("your formulas match T.ehf_step in 0 of")
    assert "no formulas yet" in T.check_scalar_step(lambda *a: None, lambda *a: None)


def test_process_noise_brings_the_failure_earlier():
    """The primer's model-change exercise: Q > 0 removes information on top of gamma."""
    assert T.outage_stop(0.13) == T.information_run(0.13)["observed_failure"] == 46
    steps = [T.outage_stop(0.13, q) for q in (0.0, 0.001, 0.01, 0.1)]
    assert all(a > b for a, b in zip(steps, steps[1:]))
    assert T.outage_stop(0.05) is None
