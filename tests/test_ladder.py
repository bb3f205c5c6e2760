"""NEES and its band by hand; the ladder's study functions on a tiny case."""

import numpy as np
import pytest

from ehf.models.cbers2 import simulate as sim
from ehf.runs import metrics
from ehf.studies import ladder as L
from ehf.runs.options import Options


def test_nees_by_hand():
    # full P: e = (1, 2), P = [[2, 1], [1, 2]], P^-1 = [[2, -1], [-1, 2]] / 3:
    # e^T P^-1 e = (2 - 4 + 8) / 3 = 2
    e = np.array([[1.0, 2.0], [0.0, 3.0]])
    P = np.array([[[2.0, 1.0], [1.0, 2.0]], [[1.0, 0.0], [0.0, 9.0]]])
    np.testing.assert_allclose(metrics.nees(e, P), [2.0, 1.0], rtol=1e-15)
    # the diagonal: 1/2 + 4/2 = 2.5 and 0 + 9/9 = 1
    np.testing.assert_allclose(metrics.nees(e, P[:, [0, 1], [0, 1]]), [2.5, 1.0], rtol=1e-15)
    with pytest.raises(ValueError, match="P must have shape"):
        metrics.nees(e, np.ones((2, 3)))


def test_nees_band_is_the_chi_square_quantiles_of_the_mean():
    # chi-square(1): 2.5 % and 97.5 % points 0.000982069, 5.023886 (tables)
    np.testing.assert_allclose(metrics.nees_band(1, 1), (0.000982069, 5.023886), rtol=1e-6)
    # mean of 10 chi-square(2) = chi-square(20) / 10: 9.590777 / 10, 34.16961 / 10
    np.testing.assert_allclose(metrics.nees_band(2, 10), (0.9590777, 3.416961), rtol=1e-6)
    with pytest.raises(ValueError):
        metrics.nees_band(0, 3)


def test_nees_of_a_consistent_estimator_lies_in_its_band():
    rng = np.random.default_rng(3)
    runs, steps, n = 30, 200, 6
    sd = rng.uniform(0.5, 2.0, (steps, n))
    e = rng.normal(size=(runs, steps, n)) * sd
    avg = np.mean([metrics.nees(e[r], sd**2) for r in range(runs)], axis=0)
    lo, hi = metrics.nees_band(n, runs)
    assert 0.9 < np.mean((avg >= lo) & (avg <= hi)) <= 1.0
    # an estimator claiming half the error variance is out of it nearly always
    avg_over = np.mean([metrics.nees(e[r], 0.5 * sd**2) for r in range(runs)], axis=0)
    assert np.mean(avg_over > hi) > 0.95


def test_score_J_is_the_pipelines_energy_ratio():
    from ehf.runs import pipeline, scoring
    a = pipeline.arrays(sim.simulate(L.window(sim.DEFAULT, 1300.0, 200.0)))
    o = Options(S_bar="attitude")
    res = pipeline.run_arrays(a, "ekf", o)
    d = scoring.energy(a, o)
    J = L.score(a, res, "ekf", d, scoring.energy_denominator(d))[2]
    assert J["attitude"] == pytest.approx(scoring.energy_ratio(res, a, d), rel=1e-12)
    d_identity = scoring.energy(a, Options())
    assert J["identity"] == pytest.approx(scoring.energy_ratio(res, a, d_identity), rel=1e-12)


def test_window_keeps_events_in_their_place_in_the_orbit():
    w = L.window(sim.STRESS, start=1200.0, duration=1200.0)
    assert w.duration == 1200.0 and w.dss_outages == ((300.0, 700.0),)
    assert np.isclose(w.arg_latitude0, np.degrees(sim.OMEGA0 * 1200.0))
    assert L.window(sim.SLEW, 1200.0, 1200.0).slew[0] == 600.0
    a = sim.simulate(sim.DEFAULT, duration=1400.0)
    b = sim.simulate(L.window(sim.DEFAULT, 1200.0, 200.0))
    # the sun in the orbital frame is the same at the same place in the orbit (to 2e-5: the
    # window's node comes from the sun at its own epoch, which moves at the ephemeris' rate,
    # not exactly at the sun-synchronous precession's)
    np.testing.assert_allclose(b[["s0x", "s0y", "s0z"]].to_numpy()[0],
                               a[["s0x", "s0y", "s0z"]].to_numpy()[2400], atol=5e-5)


def test_paired_bootstrap():
    a = np.array([1.0, 2.0, 3.0, np.nan])
    out = L.paired_bootstrap(a, a)
    assert out == dict(median=1.0, low=1.0, high=1.0, share_below_1=0.0, n=3)
    out = L.paired_bootstrap(np.array([1.0, 1.0, 1.0, 4.0]), np.array([2.0, 2.0, 2.0, 2.0]))
    assert out["median"] == 0.5 and out["share_below_1"] == 0.75 and out["low"] <= 0.5


@pytest.fixture(scope="module")
def tiny():
    scenario = L.window(sim.DEFAULT, 1200.0, 300.0)
    rungs = [L.Variant("ekf", "ekf"), L.Variant("mekf", "mekf"),
             L.Variant("ehf|attitude", "ehf", "attitude", 0.01)]
    return L.run_scenario("tiny", scenario, Options(), n_runs=3, rungs=rungs)


@pytest.mark.slow        # a small ladder of every filter: about 15 s
def test_ladder_tables_on_a_tiny_case(tiny):
    assert len(tiny.errors) == 3 * 3 * 6 and len(tiny.runs) == 9
    t = L.error_table(tiny)
    ekf = t[t.variant == "ekf"].iloc[0]
    assert ekf["ratio"] == ekf["low"] == ekf["high"] == 1.0 and ekf["runs"] == 3
    n = L.nees_table(tiny)
    row = n[(n.variant == "mekf") & (n.block == "all")].iloc[0]
    assert (row["low"], row["high"]) == metrics.nees_band(6, 3)
    assert row["mean_nees"] == pytest.approx(np.nanmean(tiny.nees[("tiny", "mekf", "all")]))
    e = L.energy_table(tiny)
    h = e[e.variant == "ehf|attitude"].iloc[0]
    assert h["bound"] == pytest.approx(100.0) and h["S_bar"] == "attitude"
    assert 0 < h["median_J"] < h["bound"] and h["share_below"] == 1.0
    assert set(e[e.variant == "ekf"]["S_bar"]) == set(L.S_BARS)
    c = L.cost_table(tiny)
    assert list(c.index) == ["ekf", "mekf", "ehf|attitude"] and (c["us_per_step"] > 0).all()


@pytest.mark.slow        # a small ladder of every filter: about 15 s
def test_ladder_figures_on_a_tiny_case(tiny):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    for fig in (L.figure_errors(L.error_table(tiny)), L.figure_nees(L.nees_table(tiny)),
                L.figure_energy(L.energy_table(tiny))):
        for ax in fig.axes:
            assert ax.get_xlabel() and ("[" in ax.get_xlabel())
        plt.close(fig)


@pytest.mark.slow        # a small ladder of every filter: about 15 s
def test_q_sweep_and_matching(tiny):
    sweep, _ = L.q_sweep("default", [0.5, 2.0], n_runs=2, ladder=None)
    assert list(sweep["Q_scale"]) == [0.5, 2.0]
    assert np.isfinite(sweep[["attitude_rmse", "bias_rmse", "J_attitude"]].to_numpy()).all()
    import pandas as pd
    fake = pd.concat([sweep, pd.DataFrame([dict(rung="h", Q_scale=1.0, attitude_rmse=np.inf,
                                                bias_rmse=np.inf)])], ignore_index=True)
    assert L.matched(fake, "h") == [0.5, 2.0]
    fake.loc[fake.rung == "h", ["attitude_rmse", "bias_rmse"]] = 0.0
    assert L.matched(fake, "h") == []


def test_readme_ladder_numbers_are_notebook_5s_output():
    """The ladder's page (docs/ladder.md, once the README's section) quotes notebook 5's printed
    answers verbatim; nbval checks on every run that the notebook still prints them."""
    import json
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "ladder.md").read_text()
    section = page.split("# The ladder (notebook 5)", 1)[1].split("\n## ", 1)[0]
    quoted = [line for block in re.findall(r"```text\n(.*?)```", section, re.S)
              for line in block.splitlines() if line.strip()]
    assert len(quoted) >= 8
    nb = json.loads((root / "notebooks" / "05_ladder.ipynb").read_text())
    printed = "".join("".join(o.get("text", "")) for c in nb["cells"] if c["cell_type"] == "code"
                      for o in c["outputs"] if o["output_type"] == "stream")
    for line in quoted:
        assert line in printed, line
    # and the verdict below the block types no number of its own: each is one of the block's
    # (the 1% of "by more than 1%" is the first line's threshold)
    verdict = section.split("The verdict", 1)[1]
    numbers = set(re.findall(r"\d+(?:\.\d+)?(?:e-?\d+)?", "\n".join(quoted)))
    verdict = re.sub(r"notebook \d", "", verdict.split("\n\n", 1)[0])      # references
    typed = re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e-?\d+)?", verdict)
    assert typed and all(n in numbers for n in typed), [n for n in typed if n not in numbers]


@pytest.mark.slow        # a small ladder of every filter: about 15 s
def test_the_ukf_runs_on_every_record_unless_restricted():
    """The UKF is compiled, so by default it runs on every record, as the other filters do."""
    scenario = L.window(sim.DEFAULT, 1200.0, 100.0)
    rungs = [L.Variant("ekf", "ekf"), L.Variant("ukf", "ukf")]
    every = L.run_scenario("tiny", scenario, Options(), n_runs=2, rungs=rungs)
    assert (every.runs.groupby("variant").size() == 2).all() and not every.runs.diverged.any()
    one = L.run_scenario("tiny", scenario, Options(), n_runs=2, rungs=rungs, ukf_runs=1)
    assert one.runs.groupby("variant").size().to_dict() == {"ekf": 2, "ukf": 1}


@pytest.mark.slow
def test_the_ladder_runs_another_model_that_declares_an_attitude():
    """The second spacecraft on the ladder's harness: its simulator's records, its states in
    the attitude and bias blocks, its MEKF, the 'attitude' weighting its attitude gives it;
    a model without an attitude is refused in one line."""
    scenarios = L.scenarios(model="smallsat")
    assert list(scenarios) == ["default"]
    scenario, options = scenarios["default"]
    rungs = [L.Variant("ekf", "ekf"), L.Variant("mekf", "mekf"),
             L.Variant("ehf|attitude", "ehf", "attitude", 0.1)]   # below its limit, about 0.76
    lad = L.run_scenario("default", scenario, options, n_runs=2, rungs=rungs)
    assert set(lad.errors["state"]) == {"phi", "theta", "psi", "b_x", "b_y", "b_z"}
    table = L.error_table(lad, "attitude")
    assert (table["median"] < 0.1).all() and not lad.runs["diverged"].any()
    assert {b for (_, _, b) in lad.nees} == set(L.metrics.NEES_BLOCKS)
    h = lad.runs[lad.runs["variant"] == "ehf|attitude"].iloc[0]
    assert h["J_attitude"] < h["bound"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="declares none"):
        L.run_scenario("default", L.scenarios(model="pendulum")["default"][0],
                       Options(model_name="pendulum"), n_runs=1)
