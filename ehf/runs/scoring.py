"""Scoring a run: the one place that turns a filter's :class:`~ehf.core.recursion.RunResult`
on a record into the numbers it is judged by.

* per state, against truth: :func:`ehf.runs.metrics.error_scores` (RMSE, MSE/P, mean P,
  NEES, largest error), or NaN where the filter stopped (:func:`state_scores`);
* per run: :func:`run_summary`, the share of steps where Eq. 15 held, the share that ran the
  filter's own gamma, Eq. 6's energy ratio J of the estimate the filter's promise is about,
  the gamma, whether the promise ``J < 1/gamma`` covers the run at all
  (:func:`bound_applies`) and, only where it does, the bound; the status, and where and
  why a filter stopped;
* Eq. 6 on a record: the disturbances its truth implies (:func:`energy`), their energy
  (:func:`energy_denominator`, shared by every filter) and J (:func:`energy_ratio`).

:func:`ehf.runs.pipeline.compare` builds ``metrics.csv`` from these, and
:func:`ehf.runs.pipeline.score_record` the rows of the Monte Carlo studies and campaigns
(:data:`MC_COLUMNS`); the ladder scores its rungs with them too.
"""

from __future__ import annotations

import numpy as np

from ehf.filters import registry
from ehf.models.cbers2 import STATE
from ehf.runs import energy as eq6
from ehf.runs.metrics import error_scores, nominal_share
from ehf.runs.options import ENGINE, resolve_engine

#: The :class:`~ehf.core.recursion.RunResult` field of each estimate a promise can be about.
ESTIMATES = {"predicted": "x_prior", "filtered": "x"}

#: The columns of a Monte Carlo's per-run table (:func:`ehf.runs.pipeline.score_record`).
MC_COLUMNS = ("filter", "state", "rmse", "mse_over_P", "mean_P", "feasible_share",
              "nominal_share", "energy_ratio")


# ----------------------------------------------------------------------------- Eq. 6 on a record

def energy(a, options, engine=ENGINE):
    """What the energy ratio of Eq. 6 needs from a record with truth, or None.

    Returns ``(w, v, weights)``: the disturbances the truth implies under the model
    (:func:`ehf.filters.fast.disturbances` / :func:`ehf.runs.energy.disturbances`), ``w`` already
    divided by ``sqrt(q_scale)`` so that one Q weighs every step, and the weights
    ``(S_bar, x0_error, P0, Q, R)``. None without truth, or when a gap was bridged (its
    sub-steps have no truth).
    """
    if a.truth is None or np.any(a.substeps > 1):
        return None
    model = options.model()
    if resolve_engine(engine) == "numba" and getattr(model, "generated", None) is not None:
        from ehf.filters import fast
        w, v = fast.disturbances(model, a.truth, a.y, a.u, a.s, a.dt)
    else:
        w, v = eq6.disturbances(model, a.truth, a.y, list(zip(a.u, a.dt)), [(s,) for s in a.s])
    P0, Q, R = options.matrices(a.dt_nominal)
    w = w / np.sqrt(np.maximum(a.q_scale, 1e-300))[:, None]
    x0 = options.initial_state(a.record).x
    return w, v, (options.S_bar_matrix(), a.truth[0] - x0, P0, Q, R)


def energy_denominator(disturbance):
    """The denominator of Eq. 6's J for a record (the same for every filter), or NaN.

    ``disturbance`` is :func:`energy`'s ``(w, v, weights)`` (None without truth).
    """
    if disturbance is None:
        return np.nan
    w, v, (S_bar, x0e, P0, Q, R) = disturbance
    try:
        return eq6.energy_terms(np.zeros((1, len(x0e))), S_bar, x0e, P0, w, Q, v,
                                R)["denominator"]
    except ValueError:                  # a disturbance outside the range of a singular Q
        return np.nan


def energy_ratio(result, a, disturbance, denominator=None, filter="ekf", S_bar=None):
    """Eq. 6's energy ratio J of a run (NaN where it cannot be had): the error energy of
    the estimate the filter's promise is about (:attr:`ehf.filters.registry.Filter.guaranteed`; the
    predicted one but for an a-posteriori filter) over the disturbance energy.

    ``denominator``: :func:`energy_denominator` of the record, when several filters share
    it; ``S_bar``: the error weight (default the options' of ``disturbance``).
    """
    estimate = getattr(result, ESTIMATES[registry.get(filter).guaranteed])
    if disturbance is None or len(estimate) < len(a.t):
        return float("nan")
    if denominator is None:
        denominator = energy_denominator(disturbance)
    if np.isnan(denominator):
        return float("nan")
    try:
        return eq6.ratio(eq6.error_energy(
            estimate - a.truth, disturbance[2][0] if S_bar is None else S_bar), denominator)
    except ValueError:                  # non-finite errors: a run that went off scale
        return float("nan")


# ----------------------------------------------------------------------------- one run

def bound_applies(filter, options, result, a, linear=None):
    """Whether the H-infinity promise ``J < 1/gamma`` of Eq. 6 covers this run at all.

    It is a theorem about a *linear* model (:mod:`ehf.studies.guarantee`), for the filter
    it was proved for, run as that filter at every step. So it applies only where all of
    these hold: the model is linear (``linear``, default the options' model's ``linear``
    attribute; CBERS-2's is False); the filter is an H-infinity filter with a gamma > 0 and
    ran that gamma at every step (no EKF steps, no bounded ones); no measurement was
    refused by the innovation gate and no gap bridged (either changes the filter); and the
    condition its estimate needs held at every step. For the paper's predictor-form
    filters that is the a-priori condition ``P^-1 - gamma S_bar > 0``, which only the
    ``"guard"`` policy tests (it ran gamma only where the condition held, with a margin):
    Eq. 15 alone is necessary, not sufficient. For the a-posteriori EHF it is Eq. 15.
    """
    linear = bool(getattr(options.model(), "linear", False)) if linear is None else linear
    gamma = options.nominal_gamma(filter)
    if not (linear and gamma > 0 and len(result.x) == len(a.t)):
        return False
    if np.any(result.gamma_used != gamma) or np.any(result.rejected) or np.any(a.substeps > 1):
        return False
    if registry.get(filter).guaranteed == "filtered":
        return bool(np.all(result.feasible))
    return options.infeasible == "guard"


def stop_message(filter, t, failure):
    """One line on a filter that stopped: which, where (step and time) and why."""
    return f"{filter} stopped at step {failure.step} (t = {t[failure.step]:.10g} s): {failure}"


def run_summary(a, filter, result, failure, options, disturbance, denominator):
    """The numbers of one run of ``filter`` on the record ``a``, beyond its per-state ones.

    Parameters
    ----------
    a : ehf.runs.pipeline.Arrays
    filter : str
    result : ehf.core.recursion.RunResult
        The run, or the steps before the stop where the filter stopped.
    failure : ehf.core.recursion.FilterError or None
        Why it stopped; None where it ran to the end.
    options : ehf.runs.options.Options
        With the gamma actually used (``"max"`` resolved).
    disturbance, denominator
        :func:`energy` and :func:`energy_denominator` of the record.

    Returns
    -------
    dict
        ``feasible_share`` (Eq. 15 held), ``nominal_share`` (the filter's own gamma ran),
        ``rejected`` (measurements the gate refused), ``energy_ratio`` (J; NaN where the
        filter stopped or the record has no truth), ``gamma`` (0 for a Kalman filter),
        ``bound_applies`` (:func:`bound_applies`), ``energy_bound`` (1/gamma where it
        applies, else NaN), ``lockouts`` (how often the gate locked the filter out and P
        was widened to recover, :func:`ehf.core.recursion.recover_from_lockout`),
        ``status`` (``"ok"``, ``"diverged"``, ``"eq15_failed"``), ``stopped_step`` (-1 if
        none), ``stopped_t`` and ``message``.
    """
    gamma = options.nominal_gamma(filter)
    applies = failure is None and bound_applies(filter, options, result, a)
    return dict(
        feasible_share=float(np.mean(result.feasible)) if len(result.x) else np.nan,
        nominal_share=nominal_share(result.gamma_used, gamma),
        rejected=int(result.rejected.sum()),
        lockouts=lockouts(result.widened),
        energy_ratio=(energy_ratio(result, a, disturbance, denominator, filter)
                      if failure is None else np.nan),
        gamma=gamma, bound_applies=applies, energy_bound=1.0 / gamma if applies else np.nan,
        status="ok" if failure is None else failure.cause,
        stopped_step=-1 if failure is None else failure.step,
        stopped_t=np.nan if failure is None else a.t[failure.step],
        message="" if failure is None else stop_message(filter, a.t, failure))


def lockouts(widened):
    """The number of lock-outs in a run: the runs of steps after which P was widened."""
    w = np.asarray(widened, dtype=bool)
    return int(np.count_nonzero(w[1:] & ~w[:-1]) + (w[0] if w.size else 0))


def state_scores(a, result):
    """:func:`ehf.runs.metrics.error_scores` of a run against the truth of ``a``: NaN for
    every state where ``result`` is None (the filter stopped), None without truth."""
    if a.truth is None:
        return None
    if result is None:
        nan = np.full(a.truth.shape[1], np.nan)
        return {k: nan for k in ("rmse", "mse_over_P", "mean_P", "nees", "max_error")}
    return error_scores(a.t, result.x, result.P_diag, a.truth)


def mc_rows(filter, scores, summary, status, error, kernel_s, state=STATE):
    """A run's rows of a Monte Carlo table: one per state, :data:`MC_COLUMNS` plus
    ``status`` (``"ok"``, ``"diverged"`` or ``"failed"``: it raised), ``error`` (why;
    ``""`` when ok) and ``kernel_s`` (seconds in the filter). ``summary`` None: not scored
    (NaN shares and J). ``state``: the model's state names (CBERS-2's by default)."""
    nan = float("nan")
    shared = {k: nan if summary is None else summary[k]
              for k in ("feasible_share", "nominal_share", "energy_ratio")}
    columns = zip(state, *(scores[k].tolist() for k in ("rmse", "mse_over_P", "mean_P")))
    return [dict(filter=filter, state=s, rmse=r, mse_over_P=m, mean_P=p, **shared,
                 status=status, error=error, kernel_s=kernel_s) for s, r, m, p in columns]


__all__ = ["MC_COLUMNS", "bound_applies", "energy", "energy_denominator",
           "energy_ratio", "mc_rows", "run_summary", "state_scores", "stop_message"]
