"""Monte Carlo helpers: seeded, complete, and honest about divergence."""

import numpy as np
import pandas as pd
import pytest

from ehf.apps import plots
from ehf.models import cbers2
from ehf.runs import metrics
from ehf.studies import montecarlo as mcm
from ehf.runs.options import Options


@pytest.fixture(scope="module")
def small_mc():
    return mcm.monte_carlo(4, duration=900.0, options=Options(gamma=1e-3))


def test_error_scores_by_hand():
    """Four steps, the last two scored (the second half in time); state 0 errs by 1 and 3
    with P 1 and 9, state 1 by 0 and 2 with P 4 and 4."""
    t = [0.0, 1.0, 2.0, 3.0]
    truth = np.zeros((4, 2))
    x = np.array([[50.0, 50.0], [50.0, 50.0], [1.0, 0.0], [3.0, 2.0]])
    P = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 4.0], [9.0, 4.0]])
    m = metrics.error_scores(t, x, P, truth)
    np.testing.assert_allclose(m["rmse"], [np.sqrt(5.0), np.sqrt(2.0)])
    np.testing.assert_allclose(m["mean_P"], [5.0, 4.0])
    np.testing.assert_allclose(m["mse_over_P"], [1.0, 0.5])
    np.testing.assert_allclose(m["nees"], [1.0, 0.5])


def test_monte_carlo_is_seeded_and_complete(small_mc):
    again = mcm.monte_carlo(4, duration=900.0, options=Options(gamma=1e-3))
    pd.testing.assert_frame_equal(small_mc, again)
    assert len(small_mc) == 4 * 3 * 6 and not small_mc["diverged"].any()
    np.testing.assert_allclose(small_mc["mean_P"] * small_mc["mse_over_P"], small_mc["rmse"] ** 2)
    assert list(small_mc["seed"].unique()) == [1000, 1001, 1002, 1003]
    # Different seeds are different records.
    assert small_mc.groupby("run")["rmse"].sum().nunique() == 4


def test_diverged_runs_are_counted_not_dropped():
    mc = mcm.monte_carlo(2, duration=900.0, filters=("ehf",),
                         options=Options(infeasible="raise"))
    assert mc["diverged"].all() and mc["rmse"].isna().all()
    table = mcm.summary(mc)
    assert table.loc["ehf", ("diverged", "")] == 2


def test_summary_and_paired_ratio(small_mc):
    table = mcm.summary(small_mc)
    assert list(table.index) == ["ekf", "ehf", "soehf"]
    ekf_phi = small_mc.query("filter == 'ekf' and state == 'phi'")["rmse"]
    assert table.loc["ekf", ("phi", "mean")] == pytest.approx(ekf_phi.mean())
    paired = mcm.paired_ratio(small_mc)
    r = small_mc.query("state == 'eps_x'").pivot(index="run", columns="filter", values="rmse")
    assert paired.loc["eps_x", "median"] == pytest.approx(np.median(r["soehf"] / r["ekf"]))
    assert paired.loc["eps_x", "low"] <= paired.loc["eps_x", "median"] <= paired.loc["eps_x", "high"]
    assert paired["n"].eq(4).all()


def test_verdict_wording():
    def table(low, med, high):
        return pd.DataFrame({"median": [med], "low": [low], "high": [high],
                             "share_a_better": [0.5], "n": [10]}, index=["eps_x"])
    assert "holds;" in mcm.verdict(table(0.8, 0.9, 0.95))
    assert "fails (SOEHF worse);" in mcm.verdict(table(1.05, 1.1, 1.2))
    assert "not supported" in mcm.verdict(table(0.97, 1.0, 1.02))
    assert "0.9000 [95 % CI 0.8000-0.9500]" in mcm.verdict(table(0.8, 0.9, 0.95))
    # Significant but tiny differences say so.
    assert "holds, but by less than 1 %" in mcm.verdict(table(0.995, 0.996, 0.998))
    assert "fails (SOEHF worse), but by less than 1 %" in mcm.verdict(table(1.002, 1.004, 1.006))


def test_largest_feasible_gamma():
    rows = []
    for g, share, div in ((1e-4, 1.0, 0), (1e-3, 1.0, 0), (1e-2, 0.8, 0), (1e-1, 0.1, 3)):
        for s in cbers2.STATE:
            rows.append(dict(gamma=g, filter="soehf", state=s, rmse=1.0, feasible_share=share,
                             diverged=div))
    assert mcm.largest_feasible_gamma(pd.DataFrame(rows)) == 1e-3
    assert np.isnan(mcm.largest_feasible_gamma(pd.DataFrame(rows).assign(feasible_share=0.5)))


def test_gamma_sweep_shapes():
    sweep = mcm.gamma_sweep([1e-4, 1e-1], n_runs=2, duration=600.0)
    assert set(sweep["gamma"]) == {1e-4, 1e-1} and set(sweep["filter"]) == {"ehf", "soehf"}
    low = sweep.query("gamma == 1e-4 and state == 'phi'")["feasible_share"]
    high = sweep.query("gamma == 1e-1 and state == 'phi'")["feasible_share"]
    assert (low == 1.0).all() and (high < 1.0).all()


def test_notebook_figures_have_labels():
    import matplotlib
    matplotlib.use("Agg")
    from ehf.models.cbers2 import derivation as d
    fig = plots.frames_figure()
    ax = fig.axes[0]
    assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title()
    ex = d.expressions()
    fig = plots.hessian_sparsity(ex["f_hessians"], ex["h_hessians"])
    titles = [a.get_title() for a in fig.axes if a.get_title()]
    # f1, f2, f3 and h1, h2 have second derivatives; the bias rows and IRES rows do not.
    assert len(titles) == 5 and "9 non-zero" in titles[3]


def test_a_monte_carlo_of_another_model_runs_its_simulator_and_its_states():
    """monte_carlo(model=...): the model's own simulated records, its states in its order,
    seeded (the same call gives the same table) and scored like CBERS-2's."""
    from ehf.models import catalog
    kw = dict(filters=("ekf", "ehf"), options={"gamma": 1e-4}, model="pendulum", duration=10.0)
    mc = mcm.monte_carlo(3, **kw)
    assert list(dict.fromkeys(mc["state"])) == list(catalog.get("pendulum").state)
    assert len(mc) == 3 * 2 * 2 and not mc["diverged"].any()
    pd.testing.assert_frame_equal(mc, mcm.monte_carlo(3, **kw))
    table = mcm.summary(mc)
    assert list(table.columns.get_level_values(0).unique()) == ["angle", "rate", "diverged"]
    assert (table[("angle", "mean")] < 0.1).all()        # the filters track the angle
