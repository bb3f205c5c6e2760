"""Figures readable at every parameter setting: the reference visible, limits robust, what
runs off scale named, the bands in the legend, a stopped filter drawn up to its stop."""

import matplotlib
from matplotlib.colors import to_rgb
import numpy as np
import pytest

matplotlib.use("Agg")

from ehf import data  # noqa: E402
from ehf.apps import plots
from ehf.runs.options import Options  # noqa: E402
from ehf.runs.pipeline import compare  # noqa: E402


@pytest.fixture(scope="module")
def record():
    return data.load(data.shipped())


@pytest.fixture(scope="module")
def wild(record):
    """The paper's gamma under the old bound policy: H-infinity traces far off the truth."""
    estimates, _, _ = compare(record, options=Options(infeasible="bound"))
    return estimates


@pytest.fixture(scope="module")
def paper(record):
    """The paper's gamma as ``compare`` runs it by default (the guard policy): from about
    24 min on the EHF and SOEHF jitter over whole panels, about 1e-3 deg/h apart."""
    estimates, _, _ = compare(record)
    return estimates


def _texts(ax):
    """The notes above a panel, one a line."""
    return "\n".join(plots.panel_notes(ax))


def test_estimates_are_scaled_by_the_truth_and_the_ekf_and_the_rest_is_named(record, wild):
    fig = plots.estimates_by_axis(wild, record, axis=2)               # yaw and eps_z
    psi, eps_z = fig.axes
    for ax, col in ((psi, "psi"), (eps_z, "eps_z")):
        lo, hi = ax.get_ylim()
        truth = record[f"{col}_true"]
        ekf = wild.loc[wild["filter"] == "ekf", col]
        span = max(truth.max(), ekf.max()) - min(truth.min(), ekf.min())
        assert hi - lo < 5 * max(span, 0.5)          # not +-200 deg or +-4000 deg/h
        assert lo <= truth.min() and hi >= truth.max()
        assert "SOEHF off scale: up to" in _texts(ax)
    ekf_line = next(line for line in psi.get_lines() if line.get_label() == "EKF")
    soehf_line = next(line for line in psi.get_lines() if line.get_label().startswith("SOEHF"))
    assert ekf_line.get_zorder() > soehf_line.get_zorder()          # the reference on top
    assert soehf_line.get_linestyle() != ekf_line.get_linestyle()    # and told apart


def test_true_errors_name_off_scale_filters_and_show_bands_in_the_legend(record, wild):
    fig = plots.true_errors(wild, record)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for name in ("EKF", "EHF (1st order)", "SOEHF (2nd order)"):
        assert f"±3√P {name}" in labels
    eps_z = fig.axes[5]
    assert "off scale" in _texts(eps_z)
    lo, hi = eps_z.get_ylim()
    assert hi < 5                                                    # deg/h, not thousands


@pytest.fixture(scope="module")
def working(record):
    """A gamma Eq. 15 allows at every step (S_bar si): the three filters coincide."""
    estimates, _, _ = compare(record, options=Options(S_bar="si"))
    return estimates


def test_at_a_working_gamma_nothing_is_off_scale_after_the_transient(record, working):
    estimates = working
    fig = plots.estimates_by_axis(estimates, record, axis=0)
    assert "off scale" not in _texts(fig.axes[1])                  # eps_x: all filters agree


def test_a_filter_that_stopped_is_drawn_up_to_its_stop(record):
    estimates, metrics, _ = compare(record, options=Options(infeasible="raise"))
    assert (metrics["status"] == "eq15_failed").any()
    for fig in (plots.true_errors(estimates, record), plots.estimates_by_axis(estimates, record),
                plots.P_diagonal(estimates)):
        assert len(fig.axes[0].get_lines()) >= 2


def test_the_bias_P_unit_is_deg_per_hour_squared(wild):
    fig = plots.P_diagonal(wild, ("eps_x",))
    assert fig.axes[0].get_ylabel() == "[(deg/h)$^2$]"


def test_curves_off_scale_at_the_same_value_share_one_note():
    from ehf.apps.plots import offscale_notes
    up = np.array([0.0, 5.0])
    notes = offscale_notes(-1.0, 1.0, "deg", [("ekf", up), ("ehf", up), ("soehf", 2 * up)])
    assert notes == ["EKF, EHF off scale: up to 5 deg", "SOEHF off scale: up to 10 deg"]
    assert offscale_notes(-1.0, 1.0, "deg", [("ekf", up / 10)]) == []


def _named_off_scale(fig):
    """The short names that the panels' off-scale notes name."""
    names = []
    for ax in fig.axes:
        for note in plots.panel_notes(ax):
            if " off scale: " in note:
                names += note.split(" off scale: ")[0].split(", ")
    return names


def test_the_ekf_sets_the_scale_and_is_never_named_off_scale(record, wild):
    figures = [plots.true_errors(wild, record)] + [plots.estimates_by_axis(wild, record, i)
                                                    for i in range(3)]
    for fig in figures:
        named = _named_off_scale(fig)
        assert "EKF" not in named
    # ... while the other filters still are (at the paper's gamma they leave every panel).
    assert set(_named_off_scale(figures[0])) == {"EHF", "SOEHF"}


def test_without_the_ekf_every_filter_sets_the_scale_and_is_named(record, wild):
    fig = plots.true_errors(wild[wild["filter"] != "ekf"], record)
    assert {"EHF", "SOEHF"} <= set(_named_off_scale(fig))


def test_each_band_is_drawn_in_its_filters_colour_and_the_legend_shows_it(record, wild):
    from matplotlib.colors import to_rgb
    fig = plots.true_errors(wild, record)
    names = ("ekf", "ehf", "soehf")
    for ax in fig.axes:
        drawn = {a.get_gid(): a for a in ax.get_children() if str(a.get_gid()).startswith("band ")}
        assert sorted(drawn) == sorted(f"band {n}" for n in names)
        ekf = drawn["band ekf"]            # the reference: filled, opaque, pale in its colour
        assert tuple(ekf.get_facecolor()[0]) == pytest.approx((*plots.pale(plots.COLORS["ekf"]), 1))
        ehf, soehf = drawn["band ehf"], drawn["band soehf"]       # the others: outlined
        for n, line in (("ehf", ehf), ("soehf", soehf)):
            assert to_rgb(line.get_color()) == to_rgb(plots.COLORS[n])
            assert line.get_linestyle() == matplotlib.lines.Line2D([], [], ls=plots.STYLES[n]["ls"]).get_linestyle()
        # Where the two H-infinity bands coincide, the lower one is wider: both show.
        assert ehf.get_zorder() < soehf.get_zorder() and ehf.get_linewidth() > soehf.get_linewidth()
        assert max(ehf.get_zorder(), soehf.get_zorder(), ekf.get_zorder()) < min(
            line.get_zorder() for line in ax.get_lines() if not str(line.get_gid()).startswith("band "))
    colours = {to_rgb(plots.COLORS[n]) for n in names}
    assert len(colours) == len(names)
    legend = {t.get_text(): h for t, h in zip(fig.legends[0].get_texts(),
                                              fig.legends[0].legend_handles)}
    ekf_patch = legend["±3√P EKF"]                                # exactly as drawn
    assert tuple(ekf_patch.get_facecolor()) == pytest.approx(tuple(ekf.get_facecolor()[0]))
    for n in ("ehf", "soehf"):
        patch = legend[f"±3√P {plots.LABELS[n]}"]
        assert patch.get_facecolor()[3] == 0                      # hollow, as drawn
        assert to_rgb(patch.get_edgecolor()) == to_rgb(plots.COLORS[n])
        drawn = next(a for a in fig.axes[0].get_children() if a.get_gid() == f"band {n}")
        assert patch.get_linewidth() == pytest.approx(drawn.get_linewidth())   # as wide
        assert patch.get_linestyle() == drawn.get_linestyle() or \
            patch.get_linestyle()[1] is not None                  # dashed like the line


def test_long_lines_are_drawn_as_their_envelope_with_every_peak(record, wild):
    """A record longer than the panel's pixels is drawn through plots.envelope: at most
    2 * BUCKETS points a line, each line's largest and smallest value kept, for every
    figure save_all writes."""
    n = int((wild["filter"] == "ekf").sum())
    assert n > 2 * plots.BUCKETS
    fig = plots.true_errors(wild, record)
    ekf = wild[wild["filter"] == "ekf"]
    err = ekf["eps_z"].to_numpy() - np.interp(ekf["t"], record["t"], record["eps_z_true"])
    line = next(line for line in fig.axes[5].get_lines() if line.get_label() == "EKF")
    assert len(line.get_ydata()) <= 2 * plots.BUCKETS
    assert np.nanmax(line.get_ydata()) == np.nanmax(err)
    assert np.nanmin(line.get_ydata()) == np.nanmin(err)
    for fig in (plots.estimates_by_axis(wild, record, 2), plots.P_diagonal(wild)):
        assert all(len(line.get_xdata()) <= 2 * plots.BUCKETS
                   for ax in fig.axes for line in ax.get_lines())


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt
    plt.close("all")


def _renderer(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def test_legends_and_notes_sit_off_the_data(record, wild):
    """Issue 23 item 13: the legend above the panels and the off-scale notes above each
    panel's top edge, never inside a panel's data area."""
    for fig in (plots.true_errors(wild, record), plots.estimates_by_axis(wild, record, 0),
                plots.P_diagonal(wild)):
        r = _renderer(fig)
        assert fig.legends and all(ax.get_legend() is None for ax in fig.axes)
        legend = fig.legends[0].get_window_extent(r)
        for ax in fig.axes:
            box = ax.get_window_extent(r)
            assert not legend.overlaps(box)
            if plots.panel_notes(ax):
                notes = ax._right_title.get_window_extent(r)
                assert notes.y0 >= box.y1 - 1                          # above the panel
                assert not notes.overlaps(ax._left_title.get_window_extent(r))


def test_the_sun_sensor_windows_are_shaded_and_in_the_legend(record, wild):
    windows = data.sensor_windows(record, ("dss1", "dss2"))
    assert all(windows.values())                     # the shipped orbit has both
    for fig in (plots.true_errors(wild, record), plots.estimates_by_axis(wild, record, 1)):
        for ax in fig.axes:
            for name, spans in windows.items():
                shaded = [a for a in ax.patches if a.get_gid() == f"window {name}"]
                assert len(shaded) == len(spans)
                x0 = shaded[0].get_x()
                assert (x0, x0 + shaded[0].get_width()) == pytest.approx(spans[0])
                assert all(a.get_zorder() < 1 for a in shaded)          # under the data
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "DSS1 sees the sun" in labels and "DSS2 sees the sun" in labels
    # A record without the sun sensors' columns (another model's) has no windows.
    assert plots._windows(record.drop(columns=["dss1", "dss2"]), 0.0) == {}


@pytest.mark.parametrize("fmt,magic", [("png", b"\x89PNG"), ("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_save_all_writes_the_format_and_resolution_asked_for(tmp_path, record, wild, fmt, magic):
    short = wild[wild["t"] < 300]
    paths = plots.save_all(short, record[record["t"] < 300], tmp_path, footer="f", fmt=fmt,
                           dpi=55)
    assert sorted(p.name for p in paths) == sorted(
        f"{n}.{fmt}" for n in ("fig2_roll", "fig3_pitch", "fig4_yaw", "fig5_attitude_P",
                               "fig6_bias_P", "true_errors"))
    for p in paths:
        assert p.read_bytes()[:len(magic)] == magic
    if fmt == "png":
        from PIL import Image
        assert Image.open(tmp_path / "true_errors.png").size == (858, 286)   # 15.6 x 5.2 in
    with pytest.raises(ValueError, match="format must be one of png, svg, pdf"):
        plots.save_all(short, record, tmp_path, fmt="jpg")


# Issue 23 item 13, what remained: at the paper's gamma the H-infinity filters jitter over
# whole panels from about 24 min on, the EHF lies under the SOEHF, and the EKF's band
# blended with the sun windows' shades.

def _filter_line(ax, label):
    return next(line for line in ax.get_lines() if line.get_label() == label)


def _error(estimates, record, name, col):
    g = estimates[estimates["filter"] == name]
    t = g["t"].to_numpy()
    return (t - t[0]) / 60, g[col].to_numpy() - np.interp(t, record["t"], record[f"{col}_true"])


def test_a_jittering_line_is_drawn_as_its_running_mean_inside_its_spread(record, paper):
    """The SOEHF's eps_z error moves over the whole panel within every bucket after 24 min:
    drawn as its envelope it was a block; now it is a calm line (its running mean, at most
    2 * BUCKETS points, within the series' range) and its min/max is hatched from 24 min."""
    fig = plots.true_errors(paper, record)
    eps_z = fig.axes[5]
    lo, hi = eps_z.get_ylim()
    minutes, err = _error(paper, record, "soehf", "eps_z")
    line = _filter_line(eps_z, "SOEHF (2nd order)")
    x, y = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    assert len(y) <= 2 * plots.BUCKETS
    assert np.nanmin(err) <= np.nanmin(y) and np.nanmax(y) <= np.nanmax(err)
    ex, ey = plots.envelope(minutes, err)
    assert np.array_equal(ex, x)                                   # the same points...
    late = x > 30
    assert np.median(np.abs(np.diff(ey[late]))) > hi - lo           # ... a block, as it was
    assert np.median(np.abs(np.diff(y[late]))) <= plots.CALM * (hi - lo)   # a line, now
    spread = next(a for a in eps_z.collections if a.get_gid() == "spread soehf")
    assert spread.get_hatch() == plots.HATCHES["soehf"] and spread.get_facecolor().size == 0
    xs, ys = spread.get_paths()[0].vertices.T
    assert xs.min() == pytest.approx(24.5, abs=1.5)                # from the first jitter on
    assert np.nanmin(err) <= ys.min() and ys.max() <= np.nanmax(err)


def test_a_line_that_does_not_jitter_is_its_envelope_with_every_peak(record, paper):
    """The EKF never jitters over its own panels: its line is its envelope, every peak kept,
    its initial transient (a few jittering buckets) too, and no spread is drawn for it."""
    fig = plots.true_errors(paper, record)
    for ax, col in zip(fig.axes, plots.STATE):
        ex, ey = plots.envelope(*_error(paper, record, "ekf", col))
        assert np.array_equal(np.asarray(_filter_line(ax, "EKF").get_ydata()), ey, equal_nan=True)
        assert not any(a.get_gid() == "spread ekf" for a in ax.collections)


def test_the_running_mean_follows_a_noisy_series_and_keeps_its_gaps():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 100, 12001)                              # minutes, 0.5 s steps
    level = np.where(x < 50, 1.0, -1.0)
    y = np.where(x > 24, level + 2 * rng.standard_normal(x.size), level)
    y[(x > 70) & (x < 75)] = np.nan                             # a gap
    tr = plots.trace(x, y, height=2.0, window=2.0)
    assert len(tr.x) <= 2 * plots.BUCKETS and tr.window == 2.0
    assert not tr.smoothed[tr.x < 23].any() and tr.smoothed[(tr.x > 26) & (tr.x < 48)].all()
    early = tr.x < 23
    assert np.array_equal(tr.y[early], plots.envelope(x, y)[1][early])   # untouched
    assert np.allclose(tr.y[(tr.x > 30) & (tr.x < 45)], 1.0, atol=0.5)  # the mean, not noise
    assert np.allclose(tr.y[(tr.x > 55) & (tr.x < 68)], -1.0, atol=0.5)
    assert np.isnan(tr.y[(tr.x > 70.2) & (tr.x < 74.8)]).all()           # still a gap
    s = tr.smoothed & np.isfinite(tr.y)
    assert np.all((tr.lo[s] <= tr.y[s]) & (tr.y[s] <= tr.hi[s]))         # inside its spread
    assert np.nanmin(y) == np.nanmin(tr.lo) and np.nanmax(tr.hi) == np.nanmax(y)
    assert np.isnan(tr.lo[~tr.smoothed]).all()
    # A short record (every sample a point): the same rule, per sample.
    short = plots.trace(x[3000:3600], y[3000:3600], height=2.0)
    assert len(short.x) == 600 and short.smoothed.mean() > 0.9
    assert abs(np.nanmean(short.y[short.smoothed]) - 1.0) < 0.5


def test_traces_share_the_shortest_calm_window():
    rng = np.random.default_rng(1)
    x = np.linspace(0, 100, 12001)
    noisy = 5 * rng.standard_normal(x.size)
    one, = plots.traces([(x, noisy, 1000.0)])                 # tall enough: no jitter
    assert not one.smoothed.any()
    drawn = plots.traces([(x, noisy, 2.0), (x, np.zeros_like(x), 2.0)])
    assert drawn[0].smoothed.all()
    assert plots.trace(x, noisy, 2.0, window=plots.WINDOWS[0]).calmness > plots.CALM * 2.0
    assert drawn[0].window > plots.WINDOWS[0]                 # a 1-min mean still swings
    assert drawn[0].calmness <= plots.CALM * 2.0
    assert drawn[1].window == drawn[0].window                 # one window, one legend entry
    assert drawn[0].window <= plots.LONGEST * 100


def test_the_ehf_under_the_soehf_shows_and_the_panel_says_they_coincide(record, paper):
    """The EHF and SOEHF differ by about 1e-3 deg/h: the EHF's line is drawn wider under the
    SOEHF's, in its own colour and style, and every panel says they coincide, and by how
    much (the EKF, which differs, is not named)."""
    for fig in (plots.true_errors(paper, record), plots.estimates_by_axis(paper, record, 2)):
        for ax in fig.axes:
            ehf, soehf = _filter_line(ax, "EHF (1st order)"), _filter_line(ax, "SOEHF (2nd order)")
            assert ehf.get_zorder() < soehf.get_zorder()
            assert ehf.get_linewidth() > soehf.get_linewidth()
            assert ehf.get_linestyle() != soehf.get_linestyle()
            assert to_rgb(ehf.get_color()) == to_rgb(plots.COLORS["ehf"])
            coincide = [n for n in plots.panel_notes(ax) if " coincide: at most " in n]
            assert [n.split(" coincide")[0] for n in coincide] == ["EHF, SOEHF"]


def test_coincidence_notes_name_only_what_cannot_be_told_apart():
    t = np.arange(100.0)
    a, b, c = np.sin(t), np.sin(t) + 1e-4, np.cos(t)
    assert plots.coincidence_notes([("ekf", t, c), ("ehf", t, a), ("soehf", t, b)], 2.0,
                                   "deg") == ["EHF, SOEHF coincide: at most 0.0001 deg apart"]
    assert plots.coincidence_notes([("ehf", t, a), ("soehf", t, b)], 1e-3, "deg") == []
    # A filter that stopped halfway is compared where both ran.
    assert plots.coincidence_notes([("ehf", t, a), ("soehf", t[:50], b[:50])], 2.0, "deg")


def test_no_off_scale_note_names_a_filter_that_sets_the_scale(record, paper):
    """With the EKF, the EKF alone sets each panel's scale: no note says it runs off it,
    in any figure, though the EKF's initial transient does leave some panels."""
    figures = [plots.true_errors(paper, record)] + [plots.estimates_by_axis(paper, record, i)
                                                     for i in range(3)]
    for fig in figures:
        assert "EKF" not in _named_off_scale(fig)
        assert set(_named_off_scale(fig)) <= {"EHF", "SOEHF"}
    minutes, err = _error(paper, record, "ekf", "psi")
    lo, hi = figures[0].axes[2].get_ylim()
    assert err.max() > hi or err.min() < lo                      # it does leave the panel


def test_the_legend_and_notes_sit_outside_every_panel_and_fit_the_figure(record, paper):
    """Checked through the drawn artists' boxes: the figure legend lies within the figure
    and overlaps no panel; each panel's notes lie above it, within the figure, clear of
    its title, the legend and every panel; no y label is pushed off the figure."""
    for fig in (plots.true_errors(paper, record), *(plots.estimates_by_axis(paper, record, i)
                                                      for i in range(3))):
        r = _renderer(fig)
        page = fig.bbox
        legend = fig.legends[0].get_window_extent(r)
        assert page.x0 <= legend.x0 and legend.x1 <= page.x1 and legend.y1 <= page.y1
        boxes = [ax.get_window_extent(r) for ax in fig.axes]
        noted = 0
        for ax, box in zip(fig.axes, boxes):
            assert not legend.overlaps(box)
            assert ax.yaxis.label.get_window_extent(r).x0 >= page.x0 - 1
            if plots.panel_notes(ax):
                noted += 1
                notes = ax._right_title.get_window_extent(r)
                assert notes.y0 >= box.y1 - 1 and notes.x1 <= page.x1 + 1
                assert not notes.overlaps(ax._left_title.get_window_extent(r))
                assert not notes.overlaps(legend)
                assert not any(notes.overlaps(other) for other in boxes)
        assert noted == len(fig.axes)                      # every panel has its notes


def test_each_legend_swatch_looks_as_its_artist_is_drawn(record, paper):
    """Every band's and every spread's swatch has its artist's colours, hatch and alpha;
    the EKF's band is opaque over the sun windows' shades, so it keeps its swatch's colour
    there (a translucent fill blended with them into a colour no swatch had)."""
    fig = plots.true_errors(paper, record)
    legend = dict(zip([t.get_text() for t in fig.legends[0].get_texts()],
                      fig.legends[0].legend_handles))
    ax = fig.axes[5]
    drawn = {a.get_gid(): a for a in ax.get_children() if a.get_gid()}
    ekf = drawn["band ekf"]
    assert ekf.get_facecolor()[0][3] == 1 and ekf.get_zorder() > max(
        p.get_zorder() for p in ax.patches if str(p.get_gid()).startswith("window "))
    assert tuple(legend["±3√P EKF"].get_facecolor()) == pytest.approx(
        tuple(ekf.get_facecolor()[0]))
    for name in ("ehf", "soehf"):
        spread = drawn[f"spread {name}"]
        swatch = next(h for label, h in legend.items()
                      if label.startswith(f"{plots.SHORT[name]} jittering:"))
        assert "-min mean" in swatch.get_label()
        assert swatch.get_hatch() == spread.get_hatch() == plots.HATCHES[name]
        assert to_rgb(swatch.get_edgecolor()) == to_rgb(spread.get_edgecolor()[0]) == \
            to_rgb(plots.COLORS[name])
        assert swatch.get_alpha() == spread.get_alpha()
        band = drawn[f"band {name}"]
        patch = legend[f"±3√P {plots.LABELS[name]}"]
        assert to_rgb(patch.get_edgecolor()) == to_rgb(band.get_color()) == \
            to_rgb(plots.COLORS[name])
    assert plots.HATCHES["ehf"] != plots.HATCHES["soehf"]        # coinciding spreads both show


def test_filters_that_coincide_with_the_ekf_are_not_named_off_scale(record, working):
    """At a working gamma the three filters coincide: what of the EHF and SOEHF runs off
    scale is the EKF's initial transient, cut on purpose, so no panel names it (it named
    them in five of six); each panel says they coincide instead."""
    fig = plots.true_errors(working, record)
    assert _named_off_scale(fig) == []
    for ax in fig.axes:
        assert [n.split(" coincide")[0] for n in plots.panel_notes(ax)] == ["EKF, EHF, SOEHF"]
    # The same filters, cut off the EKF's panel scale, are named where the EKF is not shown.
    assert {"EHF", "SOEHF"} <= set(_named_off_scale(
        plots.true_errors(working[working["filter"] != "ekf"], record)))
