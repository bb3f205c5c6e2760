"""What a Monte Carlo campaign runs, and one run of it, without Dask.

A :class:`Campaign` names what to run: scenarios, filters, values of gamma and S_bar (and
of any other option, :attr:`Campaign.grid`), seeds, a record length and the options that
stay fixed. A *configuration* is one scenario, filter and set of options; a *run* is a
configuration on one seed's record, identified by ``(config, seed)`` (:func:`config_key`).
:meth:`Campaign.tasks` cuts it into :class:`Task` objects, one per record and option set
(all its filters on the same simulated record, so the filters are paired), and
:func:`run_task` runs one: the same function wherever it runs.

Where it runs is the caller's choice: on threads in this process (:func:`run_here`, what
the Monte Carlo studies of :mod:`ehf.studies.montecarlo` do without a scheduler), or on
Dask workers, streamed into a resumable store (:mod:`ehf.studies.campaign`). Both give the
same rows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import socket
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import pandas as pd

from ehf.filters import registry
from ehf import data
from ehf.models import catalog
from ehf.models.cbers2 import simulate as sim
from ehf.models.cbers2 import STATE
from ehf.runs.options import ENGINE, Options, resolve_engine
from ehf.runs.pipeline import arrays, score_record, workers_for
from ehf.runs.scoring import MC_COLUMNS

__all__ = ["Campaign", "Task", "config_key", "pending", "parse_seeds", "run_task",
           "run_tasks", "run_here", "failed_rows", "warm", "as_monte_carlo", "KEY", "LABELS"]

#: What identifies a run: its configuration's hash (:func:`config_key`) and its seed.
KEY = ("config", "seed")
#: The columns that name a configuration in tables (``config`` is their hash).
LABELS = ("scenario", "duration", "filter", "gamma", "S_bar", "infeasible")



def config_key(record, filter, options, engine):
    """The hash naming a configuration: everything that defines a run but its seed.

    Parameters
    ----------
    record : ehf.models.cbers2.simulate.Scenario or ModelScenario
        The scenario with its record length; its ``seed`` is ignored.
    filter : str
    options : ehf.runs.options.Options
    engine : {"numba", "numpy"}
        Part of the key: the engines agree to 1e-10, not bit for bit.
    """
    settings = options.as_dict()
    if settings["model_name"] == catalog.DEFAULT:
        del settings["model_name"]    # CBERS-2's keys as they were before models had names
    what = {"scenario": dataclasses.asdict(dataclasses.replace(record, seed=0)),
            "filter": filter, "options": settings, "engine": engine}
    text = json.dumps(what, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Task:
    """One simulated record and one set of options, run with each of ``filters``.

    Plain data, pickled to the workers, which run it with :func:`run_task`.
    """

    scenario: str                   # its name in tables
    record: object                  # the scenario (sim.Scenario or ModelScenario), length applied
    seed: int
    options: Options
    filters: tuple
    engine: str
    configs: tuple = None           # config_key of each filter (computed when None)

    def __post_init__(self):
        if self.configs is None:
            object.__setattr__(self, "configs", tuple(
                config_key(self.record, f, self.options, self.engine) for f in self.filters))

    def key(self, filter):
        """``(config, seed)`` of this task's run of ``filter``."""
        return self.configs[self.filters.index(filter)], self.seed

    def keys(self):
        return [(c, self.seed) for c in self.configs]

    def without(self, done):
        """This task without the filters whose run is in ``done`` (None if nothing is left)."""
        left = [(f, c) for f, c in zip(self.filters, self.configs) if (c, self.seed) not in done]
        if not left:
            return None
        filters, configs = zip(*left)
        return dataclasses.replace(self, filters=filters, configs=configs)


@dataclass(frozen=True)
class ModelScenario:
    """A declared model's simulated record (:func:`ehf.models.catalog.simulator`): the
    simulator's own settings, with the record length ``duration`` (s) and the number of
    samples it had when the campaign was planned (to size its Dask tasks)."""

    model: str
    duration: float
    samples: int
    seed: int = 0

    @classmethod
    def default(cls, model):
        """The simulator's own record: its length read from one record (seed 0)."""
        from ehf.models import catalog
        t = catalog.simulator(model)(seed=0)["t"].to_numpy(dtype=float)
        return cls(model, float(t[-1] - t[0]), len(t))

    def simulate(self, seed):
        from ehf.models import catalog
        return catalog.simulator(self.model)(seed=seed, duration=self.duration)


def record_steps(record):
    """About how many samples a task's record has: a CBERS-2 scenario's or a model's."""
    if isinstance(record, ModelScenario):
        return record.samples
    return int(record.duration / record.dt) + 1


def simulate(record, seed):
    """The record of a task: a CBERS-2 scenario's, or a declared model's (:class:`ModelScenario`)."""
    if isinstance(record, ModelScenario):
        return record.simulate(seed)
    return sim.simulate(record, seed=seed)


def _scenario(value, model=catalog.DEFAULT):
    if model != catalog.DEFAULT:
        if value != "default":
            raise ValueError(f"scenario must be 'default' for the model {model!r} (its "
                             f"simulator's own settings), got {value!r}")
        return value, ModelScenario.default(model)
    if isinstance(value, sim.Scenario):
        name = next((n for n, s in sim.SCENARIOS.items()
                     if dataclasses.replace(s, seed=0) == dataclasses.replace(value, seed=0)),
                    "custom")
        return name, value
    if value not in sim.SCENARIOS:
        raise ValueError(f"scenario must be one of {tuple(sim.SCENARIOS)} or an "
                         f"ehf.models.cbers2.simulate.Scenario, got {value!r}")
    return value, sim.SCENARIOS[value]


@dataclass(frozen=True)
class Campaign:
    """What a campaign runs: every scenario x option set x seed, with every filter.

    Parameters
    ----------
    scenarios : sequence
        Names of :data:`ehf.models.cbers2.simulate.SCENARIOS`, or :class:`ehf.models.cbers2.simulate.Scenario` objects.
    filters : sequence of str
        Names of :data:`ehf.runs.options.FILTERS`.
    seeds : sequence of int
        The record seeds, each once.
    gammas, S_bars : sequence, optional
        The values of ``gamma`` and ``S_bar`` to cross (default: that of ``options``).
    duration : float, optional
        Record length in s (default: each scenario's own, one orbit).
    options : ehf.runs.options.Options
        Everything the grid does not vary.
    engine : {"auto", "numba", "numpy"}
    grid : tuple of (str, tuple) pairs
        Further option axes, e.g. ``(("infeasible", ("guard", "bound")),)``.

    Raises
    ------
    ValueError
        For an unknown scenario or filter, a repeated or non-integer seed, a duration
        that is not positive, or any option value :class:`~ehf.runs.options.Options` refuses.
    """

    scenarios: tuple = ("default",)
    filters: tuple = registry.PAPER
    seeds: tuple = tuple(range(10))
    gammas: tuple | None = None
    S_bars: tuple | None = None
    duration: float | None = None
    options: Options = field(default_factory=Options)
    engine: str = ENGINE
    grid: tuple = ()

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        scenarios = (self.scenarios,) if isinstance(self.scenarios, (str, sim.Scenario)) \
            else tuple(self.scenarios)
        set_("scenarios", tuple(_scenario(s, self.options.model_name) for s in scenarios))
        if not self.scenarios:
            raise ValueError("a campaign needs at least one scenario")
        set_("filters", registry.check(self.filters))
        seeds = tuple(self.seeds)
        if not seeds or any(isinstance(s, bool) or int(s) != s for s in seeds):
            raise ValueError(f"seeds must be one or more integers, got {list(seeds)[:5]}")
        seeds = tuple(int(s) for s in seeds)
        if len(set(seeds)) != len(seeds):
            raise ValueError("seeds must be distinct")
        set_("seeds", seeds)
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")
        set_("engine", resolve_engine(self.engine))
        set_("grid", tuple((name, tuple(values)) for name, values in self.grid))
        names = [name for name, _ in self.axes()]
        if len(set(names)) != len(names):
            raise ValueError(f"an option is given twice among gammas, S_bars and grid: {names}")
        for name, values in self.axes():
            if not values:
                raise ValueError(f"no values given for {name}")
        _check_size(len(seeds) * len(self.scenarios) * math.prod(
            len(values) for _, values in self.axes()))
        self.option_sets()                  # every combination checked now, not on a worker

    def axes(self):
        """The options the campaign varies, with their values: gamma, S_bar, then the grid."""
        axes = [("gamma", self.gammas), ("S_bar", self.S_bars), *self.grid]
        return [(name, tuple(values)) for name, values in axes if values is not None]

    def option_sets(self):
        """Every combination of the axes' values, as checked :class:`Options`."""
        axes = self.axes()
        names = [name for name, _ in axes]
        out = []
        for values in itertools.product(*(v for _, v in axes)):
            changes = {n: (tuple(v) if isinstance(v, list) else v) for n, v in zip(names, values)}
            out.append(self.options.replace(**changes))
        return out

    def tasks(self):
        """Every task, seed by seed, so that an interrupted campaign has whole seeds."""
        settings = []                   # (name, record, options, configs), hashed once each
        for name, record in self.scenarios:
            if self.duration is not None:
                record = dataclasses.replace(record, duration=float(self.duration))
            for opts in self.option_sets():
                configs = tuple(config_key(record, f, opts, self.engine) for f in self.filters)
                settings.append((name, record, opts, configs))
        return [Task(name, record, seed, opts, self.filters, self.engine, configs)
                for seed in self.seeds for name, record, opts, configs in settings]

    def keys(self):
        """Every ``(config, seed)`` of the campaign, each once."""
        return list(dict.fromkeys(k for t in self.tasks() for k in t.keys()))


def pending(tasks, done):
    """``tasks`` without the runs in ``done`` nor any run twice (a value repeated in an
    axis names the same runs again): each ``(config, seed)`` is sent at most once."""
    seen, out = set(done), []
    for task in tasks:
        left = task.without(seen)
        if left is not None:
            out.append(left)
            seen.update(left.keys())
    return out


def parse_seeds(text):
    """``"N"`` for seeds 0 ... N-1, or ``"A:B"`` for A ... B-1 (a ValueError otherwise, and
    for more than :data:`MAX_RECORDS` seeds)."""
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":"))
        else:
            a, b = 0, int(text)
    except ValueError:
        raise ValueError(f"--seeds takes N or A:B (integers), got {text!r}") from None
    if b <= a:
        raise ValueError(f"--seeds {text!r} names no seed")
    _check_size(b - a)
    return tuple(range(a, b))


#: The most records (seeds x scenarios x option sets) one campaign plans: its tasks are
#: made before the first runs (about 1 kB each, and 2 s for this many), so ten million
#: seeds took 4.4 GB and minutes before any run. A larger study is several campaigns over
#: seed ranges (``--seeds A:B``) into the same store, which keeps every run once.
MAX_RECORDS = 100_000


def _check_size(records):
    if records > MAX_RECORDS:
        raise ValueError(f"a campaign of {records:,} records is more than one campaign plans "
                         f"({MAX_RECORDS:,}, ehf.studies.plan.MAX_RECORDS): run its seeds in "
                         f"ranges (--seeds A:B), each into the same store")


def _labels(task, filter):
    S_bar = task.options.S_bar
    return dict(config=task.key(filter)[0], seed=task.seed, scenario=task.scenario,
                duration=float(task.record.duration), filter=filter,
                gamma=float(task.options.gamma),
                S_bar=S_bar if isinstance(S_bar, str) else json.dumps(S_bar),
                infeasible=task.options.infeasible,
                options=json.dumps(task.options.as_dict(), sort_keys=True, default=list),
                engine=task.engine)


def _where():
    return f"{socket.gethostname()}:{os.getpid()}"


def failed_rows(task, error, run_s=float("nan")):
    """The rows that record ``task`` as failed, with ``error`` (text or exception)."""
    if isinstance(error, BaseException):
        error = f"{type(error).__name__}: {error}"
    nan = float("nan")
    labels = {f: _labels(task, f) for f in task.filters}
    return [dict(labels[f], state=s, **{c: nan for c in MC_COLUMNS[2:]}, status="failed",
                 error=str(error), kernel_s=nan, run_s=run_s, worker="", finished=time.time())
            for f in task.filters for s in _state(task)]


def _state(task):
    try:
        return task.options.model().state
    except Exception:           # noqa: BLE001 - a model that cannot load still gets its rows
        return STATE


def run_task(task):
    """Simulate the task's record and run every filter on it; never raises.

    Returns
    -------
    list of dict
        One row per filter and state, with the columns of :data:`ehf.studies.store.COLUMNS`.
    """
    start = time.perf_counter()
    try:
        model = task.options.model()
        a = arrays(simulate(task.record, task.seed), model=model)
        scored = score_record(a, task.filters, task.options, task.engine, catch=True)
    except Exception as exc:        # noqa: BLE001 - the record itself failed: every filter
        return failed_rows(task, exc, time.perf_counter() - start)
    run_s, where, now = time.perf_counter() - start, _where(), time.time()
    labels = {f: _labels(task, f) for f in task.filters}
    return [dict(labels[r["filter"]], **r, run_s=run_s, worker=where, finished=now)
            for r in scored]


def run_tasks(tasks):
    """:func:`run_task` on each of ``tasks`` in turn: the runs of one Dask task.

    Returns
    -------
    list of list of dict
        The rows of each task.
    """
    return [run_task(task) for task in tasks]


#: Samples of the short record a worker warms a declared model's filters on.
WARM_SAMPLES = 30


def warm(engine="numba", model=catalog.DEFAULT, filters=registry.PAPER):
    """Compile (or load from numba's cache) every kernel a run of ``filters`` on ``model``
    uses; returns the seconds. CBERS-2's on ten simulated seconds, another model's on the
    first :data:`WARM_SAMPLES` samples of its simulator's record."""
    start = time.perf_counter()
    if engine == "numba":
        options = Options(gamma=1e-3, model_name=model)
        if model == catalog.DEFAULT:
            a = arrays(sim.simulate(sim.DEFAULT, duration=10.0))
        else:
            m = options.model()
            record = catalog.simulator(model)(seed=0).iloc[:WARM_SAMPLES].reset_index(drop=True)
            a = arrays(data.validate(record, model=m), model=m)
        score_record(a, filters, options, "numba")
    return time.perf_counter() - start


def as_monte_carlo(rows, seeds, filters, states=STATE):
    """A campaign's rows of one configuration per filter as :func:`ehf.studies.montecarlo.monte_carlo`'s
    table (``run`` is the seed's position in ``seeds``, the rows in the order of the model's
    ``states``). A failed run raises, as it would have in
    :func:`~ehf.studies.montecarlo.monte_carlo`."""
    failed = rows[rows["status"] == "failed"]
    if len(failed):
        r = failed.iloc[0]
        raise RuntimeError(f"{len(failed.drop_duplicates(list(KEY)))} run(s) failed, e.g. "
                           f"{r['filter']} on seed {r['seed']}: {r['error']}")
    position = lambda values: {v: i for i, v in enumerate(values)}  # noqa: E731
    out = rows.assign(run=rows["seed"].map(position(seeds)),
                      diverged=rows["status"] == "diverged",
                      _f=rows["filter"].map(position(filters)),
                      _s=rows["state"].map(position(states))).sort_values(["run", "_f", "_s"])
    cols = ["run", "seed", *MC_COLUMNS, "diverged"]
    return out[cols].astype({"run": int, "seed": int, "diverged": bool}).reset_index(drop=True)



def run_here(campaign, workers=None):
    """Run ``campaign`` on threads in this process (no store, no Dask) and return its rows.

    The same tasks and :func:`run_task` as a campaign on Dask, so the same rows: one per run
    and state, in the campaign's order, with the columns of
    :data:`ehf.studies.store.COLUMNS`. The compiled filters release the GIL, so the threads
    share the cores (``workers``: default one per core).
    """
    tasks = campaign.tasks()
    with ThreadPoolExecutor(workers_for(len(tasks), campaign.engine, workers)) as pool:
        rows = [r for chunk in pool.map(run_task, tasks) for r in chunk]
    return pd.DataFrame(rows)
