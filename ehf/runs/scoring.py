"""Scoring a simulated run: every filter on one record with truth, turned into the Monte
Carlo's numbers, for the in-process Monte Carlo (:mod:`ehf.studies.montecarlo`) and the
campaigns (:mod:`ehf.studies.campaign`) alike."""

from __future__ import annotations

import time

import numpy as np

from ehf.core.recursion import FilterError
from ehf.models.cbers2 import STATE
from ehf.runs.metrics import error_scores, nominal_share
from ehf.runs.pipeline import (energy, energy_denominator, energy_ratio, nominal_gamma,
                               run_arrays, stop_message)

#: The columns of a Monte Carlo's per-run table (:func:`score_record`'s rows).
MC_COLUMNS = ("filter", "state", "rmse", "mse_over_P", "mean_P", "feasible_share",
              "nominal_share", "energy_ratio")


def score_record(a, filters, options, engine, catch=False):
    """Run every filter on one record's arrays and score it against the truth.

    The one place that turns a simulated record into Monte Carlo numbers, for the
    in-process Monte Carlo and for the campaigns of :mod:`ehf.studies.campaign` alike.

    Parameters
    ----------
    a : ehf.runs.pipeline.Arrays
        A record with truth.
    filters : sequence of str
    options : ehf.runs.options.Options
    engine : {"numba", "numpy"}
    catch : bool
        Record any other exception of a filter as ``status="failed"`` with its text
        (a campaign must not lose the run) instead of raising it.

    Returns
    -------
    list of dict
        One per filter and state: :data:`MC_COLUMNS`, plus ``status`` (``"ok"``,
        ``"diverged"``: a :class:`~ehf.core.recursion.FilterError` stopped it, or ``"failed"``),
        ``error`` (why; ``""`` when ok) and ``kernel_s`` (seconds in the filter itself).
        Metrics are NaN where the filter did not finish.
    """
    disturbance = energy(a, options, engine)
    denominator = energy_denominator(disturbance)          # shared by every filter
    rows = []
    for name in filters:
        start = time.perf_counter()
        try:
            res = run_arrays(a, name, options, engine=engine)
        except FilterError as exc:
            rows += _unscored(name, "diverged", stop_message(name, a.t, exc),
                              time.perf_counter() - start)
            continue
        except Exception as exc:        # noqa: BLE001 - recorded with its text, never dropped
            if not catch:
                raise
            rows += _unscored(name, "failed", f"{type(exc).__name__}: {exc}",
                              time.perf_counter() - start)
            continue
        kernel = time.perf_counter() - start
        m = error_scores(a.t, res.x, res.P_diag, a.truth)
        shares = dict(feasible_share=float(np.mean(res.feasible)),
                      nominal_share=nominal_share(res.gamma_used, nominal_gamma(name, options)),
                      energy_ratio=energy_ratio(res, a, disturbance, denominator, name))
        rows += [dict(filter=name, state=state, rmse=rmse, mse_over_P=mse_over_P,
                      mean_P=mean_P, **shares, status="ok", error="", kernel_s=kernel)
                 for state, rmse, mse_over_P, mean_P in zip(
                     STATE, m["rmse"].tolist(), m["mse_over_P"].tolist(), m["mean_P"].tolist())]
    return rows


def _unscored(name, status, error, kernel):
    nan = float("nan")
    return [dict(filter=name, state=s, rmse=nan, mse_over_P=nan, mean_P=nan,
                 feasible_share=nan, nominal_share=nan, energy_ratio=nan, status=status,
                 error=error, kernel_s=kernel) for s in STATE]
