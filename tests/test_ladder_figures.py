"""The ladder's figures show every rung, also where the rungs' numbers coincide.

At half the gamma limit the EHF, SOEHF and AEHF agree to about three digits (notebook 5),
so their points and lines fall on top of each other. These tests draw such coincident
rungs and count, in the rendered image, the pixels of each filter's own colour.
"""

import matplotlib
import numpy as np
import pandas as pd
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402

from ehf.filters import registry  # noqa: E402
from ehf.studies import ladder as L  # noqa: E402

HINF = ("ehf", "soehf", "aehf")


def _pixels(fig, name, tol=40):
    """How many pixels of ``fig``, its legends left out (they show every filter anyway), are
    within ``tol`` (0-255, per channel) of ``name``'s colour."""
    for ax in fig.axes:
        if ax.get_legend() is not None:
            ax.get_legend().set_visible(False)
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    target = np.array([round(255 * c) for c in to_rgb(registry.get(name).color)])
    return int(np.all(np.abs(rgb - target) <= tol, axis=-1).sum())


def _energy_table(variants):
    rows = [dict(scenario="s", variant="ekf", S_bar=S, median_J=1e-3, max_J=3e-3, bound=np.inf,
                 share_below=np.nan, nominal_share=np.nan) for S in L.S_BARS]
    rows += [dict(scenario="s", variant=v, S_bar=v.split("|")[1], median_J=1e-3, max_J=3e-3,
                  bound=30.0, share_below=1.0, nominal_share=1.0) for v in variants]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("S", L.S_BARS)
def test_coincident_rungs_of_the_energy_figure_all_show(S):
    fig = L.figure_energy(_energy_table([f"{f}|{S}" for f in HINF]))
    seen = {f: _pixels(fig, f) for f in HINF}
    plt.close(fig)
    assert min(seen.values()) > 20, seen          # each filter's own colour is on the image


def test_the_energy_figures_markers_shrink_down_the_rungs_and_the_larger_lies_below():
    fig = L.figure_energy(_energy_table([f"{f}|identity" for f in HINF]))
    ax = fig.axes[0]
    largest = {c.get_label().split("|")[0]: c for c in ax.collections
               if c.get_label().endswith("largest J")}
    sizes = [largest[f].get_sizes()[0] for f in HINF]
    zorders = [largest[f].get_zorder() for f in HINF]
    plt.close(fig)
    assert sizes == sorted(sizes, reverse=True) and len(set(sizes)) == 3
    assert zorders == sorted(zorders) and len(set(zorders)) == 3


def test_coincident_rungs_of_the_q_sweep_both_show():
    rows = [dict(rung=f"ekf Q x{s:g}", Q_scale=s, attitude_rmse=0.01 / s, bias_rmse=0.3 / s,
                 attitude_max=0.03, J_attitude=1e-4) for s in (0.3, 1.0, 3.0)]
    rows += [dict(rung=f"{f}|attitude", Q_scale=1.0, attitude_rmse=0.01, bias_rmse=0.3,
                  attitude_max=0.03, J_attitude=4e-4) for f in ("ehf", "soehf")]
    fig = L.figure_q_sweep(pd.DataFrame(rows), title="test:")
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    seen = {f: _pixels(fig, f) for f in ("ehf", "soehf")}
    plt.close(fig)
    assert min(seen.values()) > 50, seen
    ehf, soehf = lines["ehf|attitude"], lines["soehf|attitude"]
    assert ehf.get_linewidth() > soehf.get_linewidth() and ehf.get_zorder() < soehf.get_zorder()


def test_every_rung_of_the_error_and_nees_figures_shows():
    variants = ["ekf", "ukf", "mekf"] + [f"{f}|{S}" for S in L.S_BARS for f in HINF]
    errors = pd.DataFrame([dict(scenario=s, variant=v, median=0.01, ratio=1.0, low=0.99, high=1.01,
                                runs=30) for s in ("a", "b") for v in variants])
    nees = pd.DataFrame([dict(scenario=s, variant=v, block="all", dof=6, runs=30, mean_nees=6.0,
                              low=5.0, high=7.0, share_in_band=1.0)
                         for s in ("a", "b") for v in variants])
    for fig in (L.figure_errors(errors), L.figure_nees(nees, "all")):
        seen = {f: _pixels(fig, f) for f in ("ekf", "ukf", "mekf") + HINF}
        plt.close(fig)
        assert min(seen.values()) > 20, seen
