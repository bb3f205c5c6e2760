"""The explorer, driven headless: moving a control re-runs the filters and redraws."""

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
pytest.importorskip("ipywidgets")

from ehf import data  # noqa: E402
from ehf.models.cbers2 import simulate as sim
from ehf.apps.explorer import Explorer  # noqa: E402


@pytest.fixture(scope="module")
def explorer():
    # 30 minutes: long enough to reach the first sun-sensor window (24 min).
    short = {"default": sim.simulate(duration=1800.0),
             "stress": sim.simulate(sim.STRESS, duration=1800.0)}
    return Explorer(records=short)


def line_data(ex, name="soehf", state="eps_x"):
    return ex.lines[(name, state)].get_ydata().copy()


def test_starts_with_the_paper_parameters(explorer):
    assert explorer.gamma.value == pytest.approx(1 / 3)
    assert (explorer.eta.value, explorer.xi.value) == (0.9, 1.3)
    assert all(not c.continuous_update for c in (explorer.gamma, explorer.eta, explorer.xi))
    assert "RMSE against truth" in explorer.readout.value
    assert "Eq. 15 held at" in explorer.readout.value       # the paper's gamma fails here
    assert "last update" in explorer.timing.value
    assert explorer.image.format == "png"
    assert explorer.image.value[:8] == b"\x89PNG\r\n\x1a\n" and len(explorer.image.value) > 10_000


def test_moving_gamma_reruns_and_redraws(explorer):
    before_line, before_html = line_data(explorer), explorer.readout.value
    before_png = explorer.image.value
    before = explorer.metrics.copy()
    explorer.gamma.value = 1e-4
    assert not np.allclose(line_data(explorer), before_line)
    assert explorer.image.value != before_png
    assert explorer.readout.value != before_html
    assert "Eq. 15 held at every step" in explorer.readout.value
    soehf = explorer.metrics.query("filter == 'soehf'").set_index("state")["rmse"]
    ekf = explorer.metrics.query("filter == 'ekf'").set_index("state")["rmse"]
    # At a small feasible gamma the H-infinity filter is close to the EKF again.
    assert np.allclose(soehf, ekf, rtol=0.05)
    assert not before.equals(explorer.metrics)


def test_eta_xi_record_filters_and_weighting_rerun(explorer):
    explorer.gamma.value = 1e-3
    for control, value in ((explorer.eta, 0.5), (explorer.xi, 0.1)):
        previous = explorer.metrics.copy()
        control.value = value
        assert not previous.equals(explorer.metrics), control.description
    explorer.record.value = "stress"
    assert explorer.metrics.query("filter == 'ekf' and state == 'psi'")["rmse"].item() > 0
    explorer.filters.value = "SOEHF"
    assert set(explorer.metrics["filter"]) == {"soehf"}
    assert not explorer.lines[("ekf", "phi")].get_visible()
    explorer.weighting.value = "si"
    assert explorer.eq15_summary()["soehf"]["feasible_share"] == 1.0


def test_view_toggle_shows_estimates_without_rerunning(explorer):
    runs = explorer.results
    explorer.view.value = "estimates and truth"
    assert explorer.results is runs                         # no new run
    assert explorer.lines[("truth", "eps_x")].get_visible()
    name = next(iter(explorer.results))
    drawn = explorer.lines[(name, "eps_x")].get_ydata()       # the min/max envelope of it
    estimate = explorer.results[name].x[:, 3]
    assert (drawn.max(), drawn.min()) == (estimate.max(), estimate.min())
    assert set(drawn) <= set(estimate)
    explorer.view.value = "true errors ±3√P"
    assert not explorer.lines[("truth", "eps_x")].get_visible()


def test_readout_gives_the_whole_record_gamma_limit_not_a_per_step_hint(explorer):
    """The limit shown is one a whole run survives (ehf.gamma_limit), cached per record."""
    from ehf.runs import pipeline
    from ehf.runs.options import Options
    explorer.filters.value = "EKF, EHF and SOEHF"
    explorer.record.value = "default"
    explorer.weighting.value = "identity"
    limit = pipeline.gamma_limit(explorer.records["default"], "ehf",
                                 Options(eta=explorer.eta.value, xi=explorer.xi.value))
    assert explorer.gamma_limit() == limit
    assert f"this record and S̄: {limit:.3g}" in explorer.readout.value
    assert explorer.limit_lines["ehf"].get_ydata()[0] == limit      # drawn in the atlas
    assert "given this run's P" not in explorer.readout.value


def test_atlas_shows_the_slider_the_limits_and_the_sun_windows(explorer):
    explorer.filters.value = "EKF, EHF and SOEHF"
    explorer.gamma.value = 1e-3
    assert explorer.gamma_line.get_ydata()[0] == pytest.approx(1e-3)
    for name in ("ehf", "soehf"):
        x, y = explorer.lines[("atlas", name)].get_data()
        assert explorer.lines[("atlas", name)].get_visible() and np.isfinite(y).any()
        assert explorer.limit_lines[name].get_visible()
    lo, hi = explorer.atlas.get_ylim()
    assert lo < min(explorer.gamma_limit("ehf"), 1e-3) and explorer.atlas.get_yscale() == "log"
    from ehf.apps.explorer import sun_windows
    windows = sun_windows(explorer.records[explorer.record.value])
    assert len(explorer.spans) == sum(map(len, windows.values())) > 0   # shaded, one per window
    explorer.filters.value = "EKF"
    assert not explorer.lines[("atlas", "ehf")].get_visible()
    assert not explorer.limit_lines["ehf"].get_visible()
    explorer.filters.value = "EKF, EHF and SOEHF"


def test_axes_scale_from_the_reference_and_name_what_runs_off(explorer):
    explorer.filters.value = "EKF, EHF and SOEHF"
    explorer.gamma.value = 1 / 3                       # the H-infinity filters run wild
    ax = explorer.axes["eps_x"]
    ekf = explorer.results["ekf"]
    half = slice(ekf.x.shape[0] // 2, None)
    err = ekf.x[half, 3] - explorer.records["default"]["eps_x_true"].to_numpy()[half]
    scale = max(np.abs(err).max(), 3 * np.sqrt(ekf.P_diag[half, 3]).max())
    lo, hi = ax.get_ylim()
    assert scale <= hi < 3 * scale                      # set by the EKF, not by the wild ones
    note = explorer.notes["eps_x"].get_text()
    assert "off scale" in note and "SOEHF" in note
    # the EKF sets the scale: its initial transient, cut on purpose, is never noted
    named = {name for text in (n.get_text() for n in explorer.notes.values())
             for line in text.splitlines() if " off scale" in line
             for name in line.split(" off scale")[0].split(", ")}
    assert "SOEHF" in named and "EKF" not in named
    assert "record default" in explorer.footer and "γ = 0.3333" in explorer.footer


def test_envelope_keeps_peaks_and_gaps():
    from ehf.apps.explorer import envelope
    x = np.arange(10_000.0)
    y = np.zeros_like(x)
    y[1234], y[8000] = 5.0, -7.0
    y[5000:5100] = np.nan
    ex, ey = envelope(x, y, buckets=100)
    assert ex.size == ey.size == 200
    assert np.nanmax(ey) == 5.0 and np.nanmin(ey) == -7.0
    assert np.all(np.diff(ex) >= 0)                     # still in time order
    assert np.isnan(ey[100]) and np.isnan(ey[101])      # the all-NaN bucket stays a gap
    short = np.arange(50.0)
    assert envelope(short, short, buckets=100)[1] is not None
    np.testing.assert_array_equal(envelope(short, short, buckets=100)[1], short)


def test_sun_windows_are_where_the_sun_sensors_report():
    from ehf.apps.explorer import sun_windows
    record = data.load(data.shipped("default"))
    spans = sun_windows(record)
    (a, b), = spans["dss1"]
    assert 23 < a < 26 and 57 < b < 61          # minutes, as the record's NaNs say


def test_readout_says_whether_P_is_honest(explorer):
    """NEES of each shown filter against the chi-square(6) band (ehf.runs.metrics)."""
    from ehf.runs.metrics import nees_blocks
    explorer.filters.value = "EKF and SOEHF"
    explorer.gamma.value = 1e-3
    summary = explorer.nees_summary()
    assert set(summary) == {"ekf", "soehf"}
    record = explorer.records[explorer.record.value]
    values = nees_blocks(record["t"].to_numpy(), explorer.results["ekf"].x,
                         explorer.results["ekf"].P_diag, record[list(data.TRUTH)].to_numpy())["all"]
    assert summary["ekf"]["mean"] == pytest.approx(values.mean())
    assert 0 <= summary["ekf"]["in_band"] <= 1
    assert "Is P honest?" in explorer.readout.value and "[1.24, 14.4]" in explorer.readout.value
