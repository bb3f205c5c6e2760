"""Orchestration: a record and :class:`~ehf.runs.options.Options` in, estimates and metrics out.

A record (a frame of the :mod:`ehf.data` schema) becomes the arrays the filters take
(:func:`arrays`); each filter runs on them with the chosen engine (:func:`runner`,
:func:`run_arrays`): the compiled loop of :mod:`ehf.filters.fast` or the reference driver of
:mod:`ehf.filters`, both on the same :mod:`ehf.core.recursion`. :func:`compare` runs several
filters and scores them (:mod:`ehf.runs.scoring`), as :func:`score_record` does for the
studies.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass
from functools import partial

import numpy as np
import pandas as pd

from ehf import data
from ehf.filters import extended as reference, registry
from ehf.runs import metrics, scoring
from ehf.models.cbers2 import STATE
from ehf.runs.options import ENGINE, GAMMA_MAX, Options, resolve_engine
from ehf.runs.scoring import energy, energy_denominator, stop_message
from ehf.core.recursion import FilterError


def estimate_columns(state=STATE):
    """The columns of ``estimates.csv`` for a model's state names: ``t, filter``, the state,
    the diagonal of P as ``P_<state>``, ``feasible`` (Eq. 15 held at the nominal gamma) and
    ``gamma_used``, the gamma the step ran with (the nominal gamma; less where
    ``infeasible="bound"`` bounded it; 0 for an EKF step, and always for a Kalman filter)."""
    return ("t", "filter") + tuple(state) + tuple(f"P_{s}" for s in state) + \
        ("feasible", "gamma_used")


ESTIMATE_COLUMNS = estimate_columns()


@dataclass
class Arrays:
    """A record as the arrays the filters take (one row per sample).

    Step k propagates from ``t[k]`` to ``t[k+1]`` in ``substeps[k]`` sub-steps of ``dt[k]``
    each (one, except across a gap), with Q scaled to each sub-step's interval: the
    filters' Q is for the nominal interval ``dt_nominal``, the record's median.
    """

    t: np.ndarray
    y: np.ndarray        # (N, m) measurements (CBERS-2: dss1, dss2, ires_roll, ires_pitch); NaN = missing
    u: np.ndarray        # (N, .) inputs (CBERS-2: gyro, deg/s)
    s: np.ndarray        # (N, .) signals (CBERS-2: sun vector, orbital frame)
    dt: np.ndarray       # (N,) interval of each sub-step, s
    truth: np.ndarray | None  # (N, n) or None
    substeps: np.ndarray | None = None  # (N,) sub-steps of each step; None: one each
    dt_nominal: float | None = None     # the interval Q is for; None: the median of dt
    time: data.TimeReport | None = None
    record: pd.DataFrame | None = None  # the frame they came from (a model's initial rule reads it)

    def __post_init__(self):
        if self.substeps is None:
            self.substeps = np.ones(len(self.t), dtype=np.int64)
        if self.dt_nominal is None:
            self.dt_nominal = float(np.median(self.dt))

    @property
    def q_scale(self):
        """Q of each step relative to Q of the nominal interval."""
        return self.dt / self.dt_nominal

    @property
    def gap_q(self):
        """The weight of ``Q_gap`` of each step: ``dt^2`` across a bridged gap, else 0
        (:func:`ehf.core.recursion.step_plan`)."""
        return np.where(self.substeps > 1, self.dt**2, 0.0)


def arrays(record, gap_factor=data.GAP_FACTOR, model=None):
    """Split a validated record frame into filter inputs, in the columns of ``model``'s
    schema (:func:`ehf.data.schema`; CBERS-2 by default).

    Step k propagates over ``t[k+1] - t[k]``, its own interval; the last step reuses the
    previous one. An interval longer than ``gap_factor`` times the median (a gap,
    :func:`ehf.data.time_report`) is bridged in equal sub-steps no longer than the median,
    holding the gyro output (the schema's gyro is the mean rate over the interval). A gap
    longer than :data:`ehf.data.MAX_GAP` is refused (a ValueError naming its rows).
    """
    t = record["t"].to_numpy(dtype=float)
    intervals = np.diff(t)
    intervals = np.append(intervals, intervals[-1] if intervals.size else 1.0)
    report = data.time_report(t, gap_factor)
    nominal = report.median_dt if np.isfinite(report.median_dt) else float(intervals[0])
    substeps = np.ones(len(t), dtype=np.int64)
    long = intervals > gap_factor * nominal
    too_long = np.flatnonzero(long[:-1] & (intervals[:-1] > data.MAX_GAP))
    if len(too_long):
        k = int(too_long[0])
        raise ValueError(f"the record has a gap of {intervals[k]:.6g} s between rows {k} and "
                         f"{k + 1} (t = {t[k]:.10g} s and {t[k + 1]:.10g} s), longer than the "
                         f"{data.MAX_GAP:.0f} s a run bridges: check the time column (a jump "
                         f"of the clock?) or split the record there")
    substeps[long] = np.ceil(intervals[long] / nominal).astype(np.int64)

    def block(cols):
        # Row-major, so the compiled loop reads it as it is, without a copy. Column by column:
        # selecting a list of columns from the frame costs several times more.
        return np.column_stack([record[c].to_numpy(dtype=float) for c in cols]) if cols \
            else np.zeros((len(t), 0))

    sc = data.schema(model)
    truth = block(sc.truth) if data.has_truth(record, model) else None
    return Arrays(t=t, y=block(sc.measurements), u=block(sc.inputs), s=block(sc.signals),
                  dt=intervals / substeps, truth=truth, substeps=substeps,
                  dt_nominal=float(nominal), time=report, record=record)


def workers_for(tasks, engine, workers=None):
    """Threads to use: the compiled loop releases the GIL, so tasks can share the cores."""
    if engine != "numba":
        return 1
    return max(1, min(tasks, workers or os.cpu_count() or 1))


def runner(a, filter="soehf", options=Options(), engine=ENGINE):
    """The call that runs one filter on the arrays of a record (:func:`arrays`).

    Returns its engine's ``run`` with every argument but ``progress`` bound (a
    :func:`functools.partial`, which adds no call of its own): calling it, with
    ``progress=`` optionally, returns ``(RunResult, final state)``. The filter's family
    (:mod:`ehf.filters.registry`) decides the recursion: the extended ladder, the UKF
    (:mod:`ehf.filters.ukf`) or the MEKF (:mod:`ehf.filters.mekf`, which reports its
    quaternion estimate as the same 3-2-1 angles), each compiled or not. Arguments as
    :func:`run_arrays`.
    """
    parameters = options.parameters(filter, dt=a.dt_nominal)
    state = options.initial_state(a.record)
    model = options.model()
    plan = (a.q_scale, a.substeps, a.gap_q, model.gap_rate_weight())
    family = registry.get(filter).family
    engine = resolve_engine(engine)
    if family == "multiplicative":
        from ehf.filters import mekf
        mekf.bound(model)                    # a model without an attitude: its ValueError
        return partial(mekf.run, model, parameters, state, a.y, a.u, a.dt, a.s, *plan,
                       engine=engine)
    if engine == "numba" and family == "extended":
        from ehf.filters import fast
        return partial(fast.run, model, parameters, state, a.y, a.u, a.s, a.dt, *plan)
    if engine == "numba" and family == "unscented":     # the arrays, not a tuple per step
        from ehf.filters import ukf
        return partial(ukf.run_compiled, model, parameters, state, a.y, a.u, a.s, a.dt, *plan)
    run = reference.run
    if family == "unscented":
        from ehf.filters import ukf
        run = partial(ukf.run, engine=engine)
    return partial(run, model, parameters, state, a.y, list(zip(a.u, a.dt)),
                   [(s,) for s in a.s], *plan)


def run_arrays(a, filter="soehf", options=Options(), engine=ENGINE, progress=None):
    """Run one filter on the arrays of a record (:func:`arrays`).

    Parameters
    ----------
    a : Arrays
    filter : str
        A name of :data:`ehf.filters.registry.NAMES`.
    options : Options
    engine : {"auto", "numba", "numpy"}
        ``"numba"``: the compiled loops (:mod:`ehf.filters.fast`, or the UKF's and MEKF's);
        ``"numpy"``: the reference driver of :mod:`ehf.filters` (same equations, ~20x
        slower); ``"auto"``: numba when it is installed, else numpy with a warning.
    progress : callable, optional
        ``progress(k, N)``.

    Returns
    -------
    ehf.core.recursion.RunResult
    """
    return runner(a, filter, options, engine)(progress=progress)[0]


def to_frame(t, filter, result, state=STATE):
    """Estimates of a run as a DataFrame with the columns of ``estimates.csv``."""
    return stacked(t, {filter: result}, state)


def stacked(t, results, state=STATE):
    """The estimates of several runs on times ``t``, stacked in the order given, as one
    DataFrame with the columns of ``estimates.csv`` (a run that stopped has its rows up
    to its stop). Each column is written once, straight from the results: a day's
    estimates stacked through a frame per filter took twice their memory."""
    runs = list(results.values())
    cols = {"t": np.concatenate([t[:len(r.x)] for r in runs]),
            "filter": np.repeat(np.array(list(results), dtype=object), [len(r.x) for r in runs])}
    for j, name in enumerate(state):
        cols[name] = np.concatenate([r.x[:, j] for r in runs])
    for j, name in enumerate(state):
        cols[f"P_{name}"] = np.concatenate([r.P_diag[:, j] for r in runs])
    cols["feasible"] = np.concatenate([r.feasible for r in runs])
    cols["gamma_used"] = np.concatenate([r.gamma_used for r in runs]).astype(float, copy=False)
    return pd.DataFrame(cols, columns=list(estimate_columns(state)), copy=False)


def as_options(options, model=None):
    """``options`` as :class:`Options`: an Options, or a mapping of its fields (checked as
    Options checks them); anything else is a TypeError. ``model`` (a name, module path,
    file or declared model object, :mod:`ehf.models.catalog`) replaces its model."""
    name = None
    if model is not None:
        from ehf.models import catalog
        name = model if isinstance(model, str) else catalog.register(model)
    if isinstance(options, Mapping):
        # made for the model at once: x0, P0, Q, R, S_bar are the model's sizes
        return Options(**dict(options, **({} if name is None else {"model_name": name})))
    if not isinstance(options, Options):
        raise TypeError(f"options must be an ehf.Options or a mapping of its fields, got "
                        f"{type(options).__name__}")
    if name is not None and name != options.model_name:
        options = options.replace(model_name=name)
    return options


def run(record, filter="soehf", options=Options(), engine=ENGINE, model=None):
    """Run a filter on a record (CBERS-2's by default, or of ``model``'s schema).

    Parameters
    ----------
    record : pandas.DataFrame
        A record of the ``ehf.data`` schema (e.g. ``ehf.data.load(ehf.data.shipped())``).
    filter : {"ekf", "ehf", "soehf"}
    options : Options or mapping
        The paper's parameters unless changed, e.g. ``Options(gamma=1e-3)`` or
        ``{"gamma": 1e-3}``.
    engine : {"auto", "numba", "numpy"}
        See :func:`run_arrays`.
    model : str or ehf.models.declare.Model, optional
        The model (:func:`ehf.models.catalog.get`); default the options' (CBERS-2).

    Returns
    -------
    pandas.DataFrame
        Columns ``t, filter``, the state (CBERS-2: ``phi, theta, psi, eps_x, eps_y, eps_z``
        in deg, deg/h), the diagonal of P as ``P_<state>``, ``feasible`` (Eq. 15 held) and
        ``gamma_used`` (the gamma each step ran with; 0 for an EKF step).
    """
    options = as_options(options, model)
    m = options.model()
    record = data.validate(record, source="record", model=m)
    a = arrays(record, model=m)
    engine = resolve_engine(engine)
    result = run_arrays(a, filter, resolve_gamma(a, (filter,), options, engine), engine)
    return to_frame(record["t"].to_numpy(dtype=float), filter, result, m.state)


def compare(record, filters=registry.PAPER, options=Options(), engine=ENGINE, progress=None,
            workers=None, model=None, probe=None):
    """Run several filters on one record; return estimates, metrics and the raw results.

    With the compiled engine the filters run concurrently on up to ``workers`` threads
    (default: one per core); ``progress(filter, k, N)`` may then be called from several
    threads.

    With truth, ``nees`` is the mean over the scored window of each state's normalised
    squared error ``e_i^2 / P_ii`` (1 for an honest P; :mod:`ehf.runs.metrics`), and
    ``energy_ratio`` is Eq. 6's J of each filter's predicted estimates (error
    energy weighted by S_bar over the disturbance energy the truth implies, weighted by
    P0, Q and R) beside ``energy_bound`` = 1/gamma, which an H-infinity filter promises
    when the a-priori condition holds at every step (:mod:`ehf.studies.guarantee`).

    With ``gamma = "max"``, ``probe(filter, i, gamma, feasible)`` (if given) is called
    after each whole run of the bisection (:func:`limit_on_arrays`).

    A filter that stops (it diverged, or Eq. 15 failed under ``infeasible="raise"``)
    stops alone: its rows up to the failing step are kept, the other filters run to the
    end, and its metrics rows say why (``status``, ``stopped_step``, ``stopped_t``,
    ``message``) with NaN scores.

    Returns
    -------
    estimates : pandas.DataFrame
        The ``estimates.csv`` table, filters stacked.
    metrics : pandas.DataFrame
        RMSE per filter and state (with truth) or innovation statistics (without),
        the scored window, the share of feasible steps and the status of each filter
        (``"ok"``, ``"diverged"`` or ``"eq15_failed"``).
    results : dict
        ``filter -> RunResult`` (only the steps before the stop, for a filter that stopped).
    """
    filters = registry.check(filters)
    options = as_options(options, model)
    m = options.model()
    record = data.validate(record, source="record", model=m)
    t = record["t"].to_numpy(dtype=float)
    w = metrics.converged_window(t)
    a = arrays(record, model=m)
    engine = resolve_engine(engine)
    options = resolve_gamma(a, filters, options, engine, probe)
    stop = threading.Event()
    pool = ThreadPoolExecutor(workers_for(len(filters), engine, workers))
    try:
        runs = [pool.submit(runner(a, name, options, engine),
                            progress=_reporter(progress, name, stop)) for name in filters]
        wait(runs)
    except BaseException:               # Ctrl-C: every filter stops at its next chunk
        stop.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    findings = "; ".join(data.quality(record, m))  # what the record itself looks like
    disturbance = energy(a, options, engine)
    denominator = energy_denominator(disturbance)          # shared by every filter
    results, rows = {}, []
    for name, run in zip(filters, runs):
        failure = run.exception()
        if failure is not None and not isinstance(failure, FilterError):
            raise failure
        res = run.result()[0] if failure is None else failure.partial
        results[name] = res
        if a.truth is not None:
            table = metrics.score_table(scoring.state_scores(a, None if failure else res),
                                        m.state, m.state_units)
        else:
            inn = res.innovation if failure is None else np.full((len(t), m.m), np.nan)
            table = metrics.innovation_metrics(t, inn, m.measurements, m.measurement_units)
        table.insert(0, "filter", name)
        table["t_from"], table["t_to"] = t[w][0], t[-1]
        for key, value in scoring.run_summary(a, name, res, failure, options, disturbance,
                                              denominator).items():
            table[key] = value
        table["gaps"] = len(a.time.gaps)
        table["longest_gap"] = a.time.longest_gap
        table["data_quality"] = findings
        rows.append(table)
    return stacked(t, results, m.state), pd.concat(rows, ignore_index=True), results


def _reporter(progress, name, stop):
    """The ``progress(k, N)`` of one filter's run: ``progress(name, k, N)`` (if given), and a
    :class:`Stopped` once ``stop`` is set (the engines call it between chunks)."""
    def report(k, n):
        if stop.is_set():
            raise Stopped(f"{name} stopped at step {k} of {n}: interrupted")
        if progress is not None:
            progress(name, k, n)
    return report


class Stopped(KeyboardInterrupt):
    """A filter's run stopped because the caller was interrupted (:func:`compare`)."""


def score_record(a, filters, options, engine, catch=False):
    """Run every filter on one simulated record's arrays and score it against the truth:
    the rows of the Monte Carlo studies (:mod:`ehf.studies.montecarlo`) and the campaigns
    (:mod:`ehf.studies.campaign`), scored as :func:`compare` scores (:mod:`ehf.runs.scoring`).

    Parameters
    ----------
    a : Arrays
        A record with truth.
    filters : sequence of str
    options : Options
        With a numeric gamma.
    engine : {"numba", "numpy"}
    catch : bool
        Record any other exception of a filter as ``status="failed"`` with its text
        (a campaign must not lose the run) instead of raising it.

    Returns
    -------
    list of dict
        One per filter and state (:func:`ehf.runs.scoring.mc_rows`): :data:`ehf.runs.scoring.MC_COLUMNS`,
        ``status`` (``"ok"``, ``"diverged"``: a :class:`~ehf.core.recursion.FilterError`
        stopped it, or ``"failed"``), ``error`` and ``kernel_s``. Scores are NaN where the
        filter did not finish.
    """
    disturbance = energy(a, options, engine)
    denominator = energy_denominator(disturbance)          # shared by every filter
    unscored = scoring.state_scores(a, None)
    state = options.model().state
    rows = []
    for name in filters:
        start = time.perf_counter()
        try:
            res = run_arrays(a, name, options, engine=engine)
        except FilterError as exc:
            rows += scoring.mc_rows(name, unscored, None, "diverged",
                                    stop_message(name, a.t, exc), time.perf_counter() - start,
                                    state)
            continue
        except Exception as exc:        # noqa: BLE001 - recorded with its text, never dropped
            if not catch:
                raise
            rows += scoring.mc_rows(name, unscored, None, "failed", f"{type(exc).__name__}: {exc}",
                                    time.perf_counter() - start, state)
            continue
        kernel = time.perf_counter() - start
        summary = scoring.run_summary(a, name, res, None, options, disturbance, denominator)
        rows += scoring.mc_rows(name, scoring.state_scores(a, res), summary, "ok", "", kernel,
                                state)
    return rows


def resolve_gamma(a, filters, options, engine=ENGINE, probe=None):
    """``options`` with ``gamma = "max"`` (:data:`ehf.runs.options.GAMMA_MAX`) replaced by its
    value on the record ``a``: the smallest :func:`gamma_limit` of the H-infinity filters
    among ``filters`` (0 where there is none); other options as they are. ``probe`` as
    for :func:`limit_on_arrays`, with the filter's name first."""
    if options.gamma != GAMMA_MAX:
        return options
    engine = resolve_engine(engine)
    return options.replace(gamma=min((limit_on_arrays(
        a, f, options, engine=engine, probe=None if probe is None else partial(probe, f))
        for f in filters if registry.is_hinf(f)), default=0.0))


def gamma_limit(record, filter="ehf", options=Options(), rtol=0.01, engine=ENGINE, model=None):
    """The largest gamma for which Eq. 15 holds at every step of the whole run that uses it.

    Unlike the per-step ``gamma_max`` of a run (the largest gamma that step alone would
    have allowed, given *that* run's P), this is a run at the returned gamma, start to
    end, with ``infeasible="raise"``: it is feasible by construction.

    Parameters
    ----------
    record : pandas.DataFrame
        A record of the model's schema (:func:`ehf.data.schema`).
    filter : str
        An H-infinity filter (:data:`ehf.filters.registry.HINF`).
    options : Options
        Everything but gamma and the Eq. 15 policy.
    model : str or ehf.models.declare.Model, optional
    rtol : float
        Relative bracket at which the bisection stops: the true limit lies in
        ``[gamma, gamma * (1 + rtol))``.

    Returns
    -------
    float
        The limit (``inf`` if even very large gammas stay feasible).

    Notes
    -----
    The bisection is geometric, between a gamma that completes and one that fails; it
    assumes the feasible gammas form an interval ``[0, limit)``, as they do on CBERS-2's
    records. They need not: on the range-and-bearing robot of ``tests/models/tracker.py``
    the EHF's run completes at the returned limit and at some gammas below it, and fails
    at others in between (P depends on gamma along the run). The returned gamma is
    feasible in any case; that every smaller one is, is not promised. Each probe is one run of the filter (about 0.1 s on the compiled engine).
    ``model`` as in :func:`run`.
    """
    options = as_options(options, model)
    m = options.model()
    return limit_on_arrays(arrays(data.validate(record, source="record", model=m), model=m),
                           filter, options, rtol, engine)


def limit_on_arrays(a, filter="ehf", options=Options(), rtol=0.01, engine=ENGINE, probe=None):
    """:func:`gamma_limit` on a record's :func:`arrays`; ``probe(i, gamma, feasible)`` (if
    given) is called after each whole run, ``i`` counting them from 1 (the first, at
    ``gamma = 0``, gives the first bracket)."""
    if not registry.is_hinf(filter):
        raise ValueError(f"gamma_limit needs an H-infinity filter ({', '.join(registry.HINF)}), "
                         f"got {filter!r}")
    if not rtol > 0:
        raise ValueError(f"rtol must be > 0, got {rtol}")
    engine = resolve_engine(engine)
    runs = 0

    def told(gamma, ok):
        nonlocal runs
        runs += 1
        if probe is not None:
            probe(runs, gamma, ok)
        return ok

    def feasible(gamma):
        try:
            run_arrays(a, filter, options.replace(gamma=gamma, infeasible="raise"), engine)
            ok = True
        except FilterError:
            ok = False
        return told(gamma, ok)

    # A first bracket from the per-step limits of a run at a negligible gamma.
    try:
        first = run_arrays(a, filter, options.replace(gamma=0.0, infeasible="raise"), engine)
    except FilterError as exc:
        told(0.0, False)
        raise ValueError(f"no gamma limit: {filter} fails even at gamma = 0 ({exc})") from None
    told(0.0, True)
    hi = float(np.min(first.gamma_max))
    if not np.isfinite(hi):
        return float("inf")
    lo = 0.0
    while feasible(hi):                  # widen until a gamma fails ...
        lo, hi = hi, 2.0 * hi
        if hi > 1e300:
            return float("inf")
    if lo == 0.0:                        # ... or narrow until one completes
        lo = hi / 4.0
        while not feasible(lo):
            hi, lo = lo, lo / 4.0
            if lo < 1e-300:
                return 0.0
    while hi > lo * (1.0 + rtol):
        mid = float(np.sqrt(lo * hi))
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo
