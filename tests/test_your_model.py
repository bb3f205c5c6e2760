"""The whole workbook takes a model: a declaration the package has never seen
(tests/models/tracker.py, named by file) and the shipped smallsat go through simulate,
compare, gamma_limit and a campaign, compiled, with nothing in the package changed; and
the loader checks a declared model's columns by its declaration."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import ehf
from ehf import data
from ehf.models import catalog

TRACKER = str(Path(__file__).with_name("models") / "tracker.py")
numba_only = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                reason="numba not installed")


def ehf_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "ehf", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


@pytest.mark.slow
@numba_only
def test_a_users_declaration_file_goes_through_simulate_compare_and_gamma_limit(tmp_path):
    done = ehf_cli("simulate", "--model", TRACKER, "--out", "tr.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    done = ehf_cli("compare", "tr.csv", "--model", TRACKER, "--out", "out", "--quiet",
                   "--filters", "ekf,ehf", "--gamma", "1e-4", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    assert {p.name for p in out.iterdir()} >= {"estimates.csv", "metrics.csv", "run.json",
                                               "states.png", "P.png", "true_errors.png"}
    estimates = pd.read_csv(out / "estimates.csv")
    assert list(estimates.columns[2:5]) == ["px", "py", "heading"]
    metrics = pd.read_csv(out / "metrics.csv")
    # the filters track the robot: metres of error on a 40 m circle, from 0.5 m ranges
    rmse = metrics.set_index(["filter", "state"])["rmse"]
    assert rmse["ekf", "px"] < 2.0 and rmse["ekf", "heading"] < 0.05
    assert rmse["ehf", "px"] < 2.0
    assert json.loads((out / "run.json").read_text())["options"]["model_name"] == TRACKER
    record = data.load(tmp_path / "tr.csv", model=TRACKER)
    limit = ehf.gamma_limit(record, "ehf", model=TRACKER)
    assert 0 < limit < np.inf
    # feasible at the limit, by construction, and well below it; not at twice it. (Not
    # every gamma below it: on this model 0.95 and 0.99 x the limit fail, 0.9 and 1.0 do
    # not; the bisection's interval assumption does not hold here.)
    for gamma in (limit, 0.5 * limit):
        ehf.run(record, "ehf", {"gamma": gamma, "infeasible": "raise"}, model=TRACKER)
    with pytest.raises(ehf.runs.pipeline.FilterError):
        ehf.run(record, "ehf", {"gamma": 2 * limit, "infeasible": "raise"}, model=TRACKER)


@pytest.mark.slow
@numba_only
def test_a_campaign_runs_a_users_declaration_on_dask(tmp_path):
    done = ehf_cli("campaign", "--model", TRACKER, "--store", "st", "--seeds", "2",
                   "--workers", "1", "--filters", "ekf,ehf", "--gamma", "1e-4", "--duration",
                   "60", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    from ehf.studies.store import Store
    rows = Store(tmp_path / "st").read()
    assert set(rows["state"]) == {"px", "py", "heading"}
    assert (rows["status"] == "ok").all() and rows["seed"].nunique() == 2
    assert (rows.loc[rows["state"] == "px", "rmse"] < 3.0).all()


@pytest.mark.slow
@numba_only
def test_both_engines_agree_on_smallsat_and_the_ekf_tracks_it():
    record = data.load(data.shipped("default", "smallsat"), model="smallsat")
    fast = ehf.run(record, "soehf", {"gamma": 1e-4}, engine="numba", model="smallsat")
    ref = ehf.run(record.iloc[:400], "soehf", {"gamma": 1e-4}, engine="numpy",
                  model="smallsat")
    cols = ["phi", "theta", "psi", "b_x", "b_y", "b_z"]
    np.testing.assert_allclose(fast[cols].to_numpy()[:400], ref[cols].to_numpy(), rtol=1e-9,
                               atol=1e-9)
    _, metrics, _ = ehf.compare(record, ("ekf",), model="smallsat")
    rmse = metrics.set_index("state")["rmse"]
    # a tenth of a degree from a 0.1 deg sun sensor and a 0.2 uT magnetometer
    assert (rmse[["phi", "theta", "psi"]] < 0.1).all()


def test_the_shipped_models_are_listed_and_a_bad_name_says_what_exists():
    done = ehf_cli("compare", "--model", "list", cwd=".")
    assert done.returncode == 0
    for name in catalog.names():
        assert name in done.stdout
    done = ehf_cli("compare", "--model", "nosuchsat", "--out", "x", cwd=".")
    assert done.returncode != 0 and "not a shipped model" in done.stderr


def test_options_of_one_model_are_not_carried_to_another():
    o = ehf.Options()
    assert o.x0 == (0.0, 0.0, 0.0, 5.76, 4.64, 2.68)           # the paper's, CBERS-2
    assert o.replace(model_name="smallsat").x0 is None          # smallsat's own rule
    with pytest.raises(ValueError, match="CBERS-2's model variants"):
        ehf.Options(model_name="smallsat", kinematics="printed")
    with pytest.raises(ValueError, match="S_bar for the model 'smallsat'"):
        ehf.Options(model_name="smallsat", S_bar="si")          # CBERS-2's units only
    # an attitude declared gives a model the attitude weighting
    assert ehf.Options(model_name="smallsat", S_bar="attitude").S_bar == "attitude"


def _smallsat():
    return data.load(data.shipped("default", "smallsat"), model="smallsat")


def test_the_loader_refuses_a_declared_measurement_in_another_unit():
    record = _smallsat()
    bad = record.copy()
    bad["sun_a"] = np.radians(bad["sun_a"])           # radians where degrees are declared
    with pytest.raises(data.RecordError, match="'sun_a'.*another unit than 'deg'"):
        data.validate(bad, model="smallsat")
    bad = record.copy()
    bad["mag_x"] = bad["mag_x"] * 1000                # nT where uT is declared
    with pytest.raises(data.RecordError, match="'mag_x'.*impossible value.*another unit"):
        data.validate(bad, model="smallsat")


def test_the_loader_holds_a_declared_model_to_its_columns_and_ranges():
    record = _smallsat()
    with pytest.raises(data.RecordError, match="missing column"):
        data.validate(record.drop(columns=["mag_z"]), model="smallsat")
    with pytest.raises(data.RecordError, match="unknown column"):
        data.validate(record.assign(dss1=1.0), model="smallsat")
    bad = record.copy()
    bad.loc[5, "gx"] = 50.0
    with pytest.raises(data.RecordError, match="'gx', line 7: impossible value 50.0"):
        data.validate(bad, model="smallsat")
    # a measurement out of range may be set missing instead, and is counted
    bad = record.copy()
    bad.loc[[3, 8], "mag_y"] = 500.0
    frame = data.validate(bad, impossible="missing", model="smallsat")
    assert frame.attrs["impossible"]["mag_y"] == 2 and frame["mag_y"].isna().sum() == 2
    # a CBERS-2 record is not a smallsat record, nor the other way round
    with pytest.raises(data.RecordError, match="unknown column"):
        data.validate(data.load(data.shipped()), model="smallsat")
    with pytest.raises(data.RecordError, match="unknown column"):
        data.validate(record)


def test_the_triad_start_is_within_the_filters_p0_of_the_truth():
    from ehf.models.smallsat.declaration import P0_SIGMA
    record = _smallsat()
    x0 = np.array(catalog.get("smallsat").initial_estimate(record))
    truth = record.iloc[0][["phi_true", "theta_true", "psi_true"]].to_numpy(dtype=float)
    assert np.all(np.abs(x0[:3] - truth) < P0_SIGMA[0] / 3)


@pytest.mark.slow
@numba_only
def test_the_papers_forgetting_factor_loses_the_soehf_on_the_robot_and_eta_one_keeps_it(tmp_path):
    """What docs/your_model.md reports: with eta = 0.9 the SOEHF diverges on the tracker at a
    gamma near 0, where the EHF tracks; with eta = 1 it tracks as the EHF does."""
    record = data.validate(catalog.simulator(TRACKER)(), model=TRACKER)
    truth = record[["px_true", "py_true"]].to_numpy()
    half = slice(len(record) // 2, None)

    def error(filter, **options):
        est = ehf.run(record, filter, dict(gamma=1e-6, **options), model=TRACKER)
        return np.sqrt(np.mean((est[["px", "py"]].to_numpy() - truth)[half] ** 2))

    ehf_error = error("ehf")
    assert ehf_error < 3.0
    assert error("soehf") > 100 * ehf_error              # eta = 0.9, the paper's
    assert error("soehf", eta=1.0) < 1.1 * ehf_error


@numba_only
def test_the_explorer_takes_a_model_its_panels_and_units_follow_it():
    pytest.importorskip("ipywidgets")
    from ehf.apps.explorer import Explorer
    from ehf.apps import served
    e = Explorer(model="smallsat")
    assert list(e.axes) == list(catalog.get("smallsat").state)
    assert e.axes["b_x"].get_ylabel() == "[deg/h]" and "uT" not in e.gamma.description
    assert e.weighting.options == catalog.get("smallsat").s_bar_names == ("identity", "attitude")
    before = e.metrics.copy()
    e.gamma.value = 1e-4                          # a slider move re-runs the filters
    assert not e.metrics.equals(before) and "$b_x$" in e.readout.value
    assert "Explorer(model='smallsat')" in served.app_source("smallsat")
    assert served.app_source() == served.APP_SOURCE       # CBERS-2's page as it was
