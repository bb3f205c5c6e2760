"""Monte Carlo campaigns on Dask: scenarios x filters x option grid x seeds, into a store.

A :class:`Campaign` names what to run: scenarios, filters, values of gamma and S_bar (and
of any other option, :attr:`Campaign.grid`), seeds, a record length and the options that
stay fixed. A *configuration* is one scenario, filter and set of options; a *run* is a
configuration on one seed's record, identified by ``(config, seed)``
(:func:`ehf.studies.plan.config_key`; what to run is :mod:`ehf.studies.plan`'s). :func:`run_campaign` sends one task per record and option set (all
its filters on the same simulated record, so the filters are paired) to Dask workers and
streams every finished run into an :class:`ehf.studies.store.Store`:

* **resumable**: runs already in the store are not sent again, so the same call after a
  crash completes the rest; a SIGKILL loses only the runs in flight;
* **loss-free**: a run that raises is stored with ``status="failed"`` and its error text,
  a filter that stops with ``status="diverged"``; a task whose worker died is re-run
  elsewhere by the scheduler, and one that cannot be run at all is stored as failed;
* **bounded**: at most about two tasks per worker are in flight, whatever the size.

By default a :class:`distributed.LocalCluster` (one single-threaded worker process per
core, listening on 127.0.0.1 only) is started and stopped around the campaign;
``scheduler="tcp://HOST:8786"`` uses an existing cluster, whose workers must be able to
``import ehf``. Tasks are module-level functions with plain data (no closures), and the
compiled kernels are warmed once per worker (:class:`Warmup`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import itertools
import logging
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field

import dask
import pandas as pd
from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

# What to run, and one run, live in ehf.studies.plan; they are named here too, as they were
# before that module (and as the command line and older code use them).
from ehf.filters import registry
from ehf.studies import plan
from ehf.studies.plan import (KEY, LABELS, Campaign, Task, as_monte_carlo,  # noqa: F401
                              config_key, failed_rows, parse_seeds, pending, run_here,
                              run_task, run_tasks, warm)
from ehf.studies.store import Store

#: Tasks in flight per worker: enough to keep every worker busy while results are written.
IN_FLIGHT_PER_WORKER = 2
#: Filter-steps a Dask task holds at least, several runs together (:func:`in_tasks`):
#: about 0.2 s of filters here (a one-orbit record with three filters is 36,000). Each
#: task costs the scheduler, the client and the messages between them about 10-15 ms of
#: CPU here, on the cores the workers use; a run is 30-60 ms of filters, too little to
#: carry that alone.
TASK_STEPS = 100_000
#: Tasks per worker a campaign is cut into at least, so that all keep busy to the end.
TASKS_PER_WORKER = 4
#: Seconds between looks at how many workers a cluster has (it may grow or shrink).
WORKERS_EVERY = 5.0
#: Seconds allowed for a local cluster to start or stop.
START_TIMEOUT = 60.0
#: Seconds allowed for a running scheduler to answer.
CONNECT_TIMEOUT = 10.0
#: Environment variables the local cluster's nannies leave out of Dask's
#: ``distributed.nanny.pre-spawn-environ`` when they start a worker. Dask sets
#: ``MALLOC_TRIM_THRESHOLD_=65536`` there to hand freed memory back to the system at once;
#: a task here frees and allocates hundreds of arrays of 100-300 kB per record, and with
#: that setting each comes back as fresh pages: simulating and scoring a record took
#: 1.4x as long on a worker as in a plain process (a fifth of the filters' time, spent
#: on page faults). glibc's default, which adapts to the program, is kept instead.
DROPPED_ENVIRON = ("MALLOC_TRIM_THRESHOLD_",)
#: The ``scheduler`` that runs a campaign on threads in this process: no cluster to start,
#: the same tasks, store and resumption (the compiled filters release the GIL).
IN_PROCESS = "in-process"
#: Seconds a local cluster takes to start and warm its workers (3-5.5 s measured on the
#: 2-core VM, docs/performance.md), and about how long one compiled filter-step takes on
#: one core, with the record's simulation and scoring (1.6-3.6 us measured): what
#: :func:`cluster_pays_off` weighs.
CLUSTER_START_SECONDS = 4.0
STEP_SECONDS = 3e-6

__all__ = ["Campaign", "Task", "run_campaign", "collect", "stored_rows", "summary",
           "config_key", "warm", "connect", "parse_seeds"]


# ---------------------------------------------------------------- on a worker

def in_tasks(tasks, workers):
    """``tasks`` cut into consecutive groups of about :data:`TASK_STEPS` filter-steps,
    one Dask task each, but into at least :data:`TASKS_PER_WORKER` groups per worker.

    Returns
    -------
    list of tuple of Task
    """
    most = max(1, math.ceil(len(tasks) / (TASKS_PER_WORKER * max(1, workers))))
    groups, group, steps = [], [], 0
    for task in tasks:
        group.append(task)
        steps += len(task.filters) * plan.record_steps(task.record)
        if steps >= TASK_STEPS or len(group) >= most:
            groups.append(tuple(group))
            group, steps = [], 0
    if group:
        groups.append(tuple(group))
    return groups


class Warmup(WorkerPlugin):
    """Warms the compiled kernels on every worker as it starts (a restarted one too)."""

    name = "ehf-warmup"

    def __init__(self, engine, model="cbers2", filters=registry.PAPER):
        self.engine, self.model, self.filters = engine, model, tuple(filters)

    def setup(self, worker):
        warm(self.engine, self.model, self.filters)


class LocalInterrupt(WorkerPlugin):
    """Lets a local cluster's workers ignore Ctrl-C, which reaches them with the command's:
    the command stops them itself, cleanly (a cluster that is not ours is never told)."""

    name = "ehf-local-interrupt"

    def setup(self, worker):
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


# ---------------------------------------------------------------- on the driver

def dashboard(client):
    """The address of the cluster's dashboard, or None when it has none (bokeh is not
    installed, or the scheduler runs without it)."""
    try:
        services = client.scheduler_info(n_workers=0).get("services", {})
        return client.dashboard_link if "dashboard" in services else None
    except Exception:           # noqa: BLE001 - a link to show, never a reason to fail
        return None


def _quiet(text):
    pass


@contextlib.contextmanager
def connect(scheduler=None, workers=None, timeout=START_TIMEOUT, say=None):
    """A Dask client: on a new local cluster (default) or on the scheduler at an address.

    Parameters
    ----------
    scheduler : str, optional
        ``"tcp://HOST:8786"`` (or ``tls://`` with distributed's security configuration) of
        a running scheduler. None starts a :class:`~distributed.LocalCluster` of
        ``workers`` single-threaded processes, listening on 127.0.0.1 only (the dashboard
        too), and stops it on exit.
    workers : int, optional
        Local workers (default: one per core).
    timeout : float
        Seconds allowed for the local cluster to start, and to stop.
    say : callable, optional
        ``say(text)``: what it is doing (starting the cluster, its dashboard's address).
    """
    say = say or _quiet
    if scheduler == IN_PROCESS:
        n = workers or os.cpu_count() or 1
        say(f"running in this process on {n} thread(s): no cluster to start")
        here = _Here(n)
        try:
            yield here
        finally:
            here.pool.shutdown(wait=True, cancel_futures=True)
        return
    if scheduler is not None:
        say(f"connecting to the scheduler at {scheduler}")
        with Client(scheduler, timeout=CONNECT_TIMEOUT) as client:
            link = dashboard(client)
            if link:
                say(f"dashboard: {link}")
            yield client
        return
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {n}")
    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
               if k not in DROPPED_ENVIRON}
    say(f"starting a local Dask cluster of {n} worker process(es) on 127.0.0.1")
    began = time.perf_counter()
    # The nannies read the environment their workers start with when they are made, here.
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               silence_logs=logging.ERROR, death_timeout=timeout)
    try:
        with Client(cluster, timeout=timeout) as client:
            client.wait_for_workers(n, timeout=timeout)
            client.register_plugin(LocalInterrupt())
            link = dashboard(client)
            say(f"cluster up in {time.perf_counter() - began:.1f} s; " +
                (f"dashboard: {link}" if link else "no dashboard (it needs bokeh)"))
            yield client
    finally:
        cluster.close(timeout=timeout)


class _Here:
    """What :func:`run_campaign` asks of a Dask client, on threads in this process
    (:data:`IN_PROCESS`)."""

    def __init__(self, workers):
        self.workers = workers
        self.pool = concurrent.futures.ThreadPoolExecutor(workers)

    def submit(self, fn, *args, pure=False):
        future = self.pool.submit(fn, *args)
        future.release = lambda: None
        return future

    def scheduler_info(self, n_workers=-1):
        return {"workers": {f"thread-{i}": {} for i in range(self.workers)}}

    def register_plugin(self, plugin):
        """Nothing: the filters were warmed in this process (:func:`warm`)."""


class _Completed:
    """``distributed.as_completed`` for the futures of :class:`_Here`: ``add`` and
    ``batches`` (those finished since the last batch)."""

    def __init__(self):
        self.pending = set()

    def add(self, future):
        self.pending.add(future)

    def batches(self):
        while self.pending:
            done, self.pending = concurrent.futures.wait(
                self.pending, return_when=concurrent.futures.FIRST_COMPLETED)
            yield list(done)


def cluster_pays_off(campaign, workers=None):
    """``(pays, seconds)``: about how many seconds the filters of ``campaign`` take per local
    worker (``workers``, default one per core; :data:`STEP_SECONDS` per filter-step), and
    whether that is more than starting a local cluster costs
    (:data:`CLUSTER_START_SECONDS`). Where it is not, :data:`IN_PROCESS` is faster."""
    n = workers or os.cpu_count() or 1
    steps = sum(len(t.filters) * plan.record_steps(t.record) for t in campaign.tasks())
    seconds = steps * STEP_SECONDS / n
    return seconds > CLUSTER_START_SECONDS, seconds


@dataclass
class Progress:
    """Counts of a campaign's runs (``(config, seed)`` each) as they finish."""

    total: int                      # runs of the campaign
    stored: int                     # already in the store when it started
    done: int = 0                   # stored by this call
    diverged: int = 0
    failed: int = 0
    started: float = field(default_factory=time.perf_counter)

    @property
    def elapsed(self):
        return time.perf_counter() - self.started

    @property
    def eta(self):
        """Seconds left at the rate so far (nan before the first run)."""
        left = self.total - self.stored - self.done
        return left * self.elapsed / self.done if self.done else float("nan")

    def line(self):
        eta = f"{self.eta:.0f} s" if math.isfinite(self.eta) else "?"
        return (f"{self.stored + self.done}/{self.total} runs ({self.done} now, {self.stored} "
                f"stored before): {self.diverged} diverged, {self.failed} failed; "
                f"{self.elapsed:.0f} s, ETA {eta}")


@dataclass
class Report:
    """What :func:`run_campaign` did."""

    progress: Progress
    workers: int                    # workers when the campaign started
    wall_s: float                   # from the first submission to the last write
    kernel_s: float                 # sum of the filters' own times, this call's runs
    run_s: float                    # sum of the tasks' times on the workers
    start_s: float                  # cluster start (or connection) and warm-up
    replaced: int = 0               # workers that left during the campaign (died, restarted)

    @property
    def overhead(self):
        """Wall time over the kernel time per worker (1 is no overhead at all)."""
        return self.wall_s / (self.kernel_s / self.workers) if self.kernel_s else float("nan")


def run_campaign(campaign, store, scheduler=None, workers=None, progress=None,
                 in_flight=None, timeout=START_TIMEOUT, say=None):
    """Run every run of ``campaign`` not yet in ``store``, storing each as it finishes.

    Parameters
    ----------
    campaign : Campaign
    store : ehf.studies.store.Store or path
    scheduler : str, optional
        Address of a running Dask scheduler; None starts a local cluster (:func:`connect`);
        :data:`IN_PROCESS` runs the tasks on threads here (faster for a campaign whose
        filters take less than a cluster's start, :func:`cluster_pays_off`).
    workers : int, optional
        Local workers or threads (default: one per core); ignored with an address.
    progress : callable, optional
        ``progress(Progress)``, called after every batch of results is stored.
    in_flight : int, optional
        Dask tasks (groups of runs, :func:`in_tasks`) submitted and not yet stored (default
        :data:`IN_FLIGHT_PER_WORKER` per worker, the workers counted every
        :data:`WORKERS_EVERY` seconds).
    say : callable, optional
        ``say(text)``: what it is doing while the campaign starts (the cluster, the
        compile) and a worker that left the cluster (it died; a local cluster's nanny
        restarts it), as the scheduler tells when the workers are counted.

    Returns
    -------
    Report
    """
    say = say or _quiet
    store = store if isinstance(store, Store) else Store(store)
    store.prepare()
    total = len(campaign.keys())
    todo = pending(campaign.tasks(), store.keys())
    count = Progress(total=total, stored=total - sum(len(t.filters) for t in todo))
    if not todo:
        return Report(count, 0, 0.0, 0.0, 0.0, 0.0)
    begin = time.perf_counter()
    with connect(scheduler, workers, timeout, say) as client:
        # The first compile happens here, once; then every worker loads it from numba's cache.
        model = campaign.options.model_name
        if campaign.engine == "numba":
            from ehf.filters import fast
            cached = fast.compiled_before(campaign.options.model())
            say("loading the compiled filters on every worker" if cached else
                f"compiling the filters for this machine (first use only, about "
                f"{fast.COMPILE_SECONDS} s)")
        warm(campaign.engine, model, campaign.filters)
        client.register_plugin(Warmup(campaign.engine, model, campaign.filters))
        seen, replaced = set(), 0

        def workers_now():
            nonlocal seen, replaced
            now = set(client.scheduler_info(n_workers=-1)["workers"])
            gone = seen - now
            if gone:
                replaced += len(gone)
                say(f"{len(gone)} worker(s) left the cluster ({', '.join(sorted(gone))}): "
                    f"died or restarted; their tasks are re-run elsewhere; {len(now)} "
                    f"worker(s) now")
            seen = now
            return max(1, len(now))

        n_workers = workers_now()
        start_s = time.perf_counter() - begin
        limit = in_flight or IN_FLIGHT_PER_WORKER * n_workers
        looked = time.perf_counter()
        count.started = time.perf_counter()
        queue = iter(in_tasks(todo, n_workers))
        running = {}
        results = _Completed() if isinstance(client, _Here) else as_completed()

        def submit():
            for group in itertools.islice(queue, max(0, limit - len(running))):
                future = client.submit(run_tasks, group, pure=False)
                running[future] = group
                results.add(future)

        submit()
        kernel = run = 0.0
        for batch in results.batches():
            rows = []
            for future in batch:
                group = running.pop(future)
                try:
                    got = future.result()
                except Exception as exc:    # noqa: BLE001 - e.g. KilledWorker: stored, not lost
                    got = [failed_rows(task, exc) for task in group]
                future.release()
                for task_rows in got:
                    rows += task_rows
                    run += task_rows[0]["run_s"] if math.isfinite(task_rows[0]["run_s"]) else 0.0
            store.append(rows)
            per_run = {tuple(r[k] for k in KEY): r for r in rows}   # a row per run x filter
            count.done += len(per_run)
            count.diverged += sum(r["status"] == "diverged" for r in per_run.values())
            count.failed += sum(r["status"] == "failed" for r in per_run.values())
            kernel += sum(r["kernel_s"] for r in per_run.values() if math.isfinite(r["kernel_s"]))
            if progress:
                progress(count)
            if in_flight is None and time.perf_counter() - looked > WORKERS_EVERY:
                # A cluster that grows (or shrinks) gets as many tasks as it can take.
                limit, looked = IN_FLIGHT_PER_WORKER * workers_now(), time.perf_counter()
            submit()
        wall = time.perf_counter() - count.started
        workers_now()                   # a last look: a worker lost near the end is told too
    return Report(count, n_workers, wall, kernel, run, start_s, replaced)


def collect(campaign, scheduler=None, store=None, workers=None, progress=None):
    """Run ``campaign`` (resuming in ``store`` if given) and return its rows.

    Without ``store`` the campaign runs in a temporary store, removed afterwards.

    Returns
    -------
    pandas.DataFrame
        The stored rows of this campaign's runs (:data:`ehf.studies.store.COLUMNS`).
    """
    if store is None:
        with tempfile.TemporaryDirectory(prefix="ehf-campaign-") as tmp:
            return collect(campaign, scheduler, os.path.join(tmp, "store"), workers, progress)
    store = Store(store)
    run_campaign(campaign, store, scheduler, workers, progress)
    return stored_rows(campaign, store)


def stored_rows(campaign, store):
    """The rows of ``store`` that belong to ``campaign``'s runs (others may share the store)."""
    wanted = pd.DataFrame(campaign.keys(), columns=list(KEY))
    store = store if isinstance(store, Store) else Store(store)
    return wanted.merge(store.read(), on=list(KEY))     # in the campaign's order


def summary(source):
    """Per configuration: runs, diverged, failed and the mean RMSE of each state.

    Parameters
    ----------
    source : ehf.studies.store.Store, path or pandas.DataFrame
        A store, or rows read from one.

    Returns
    -------
    pandas.DataFrame
        Index :data:`LABELS` (plus ``config`` where two configurations share labels),
        sorted for a store, in the order of first appearance for rows; columns ``runs,
        diverged, failed`` and the states' mean RMSE over the runs that finished (in the
        model's units; CBERS-2: deg, deg/h).
    """
    whole_store = not isinstance(source, pd.DataFrame)
    rows = (source if isinstance(source, Store) else Store(source)).read() if whole_store \
        else source
    labels = list(LABELS)
    if rows.drop_duplicates(["config"]).duplicated(labels).any():
        labels.append("config")
    runs = rows.drop_duplicates(list(KEY))
    g = runs.groupby(labels, sort=False)["status"]
    table = pd.DataFrame({"runs": g.size(), "diverged": g.apply(lambda s: (s == "diverged").sum()),
                          "failed": g.apply(lambda s: (s == "failed").sum())})
    ok = rows[rows["status"] == "ok"]
    if len(ok):
        rmse = ok.pivot_table(index=labels, columns="state", values="rmse", aggfunc="mean",
                              sort=False)
        order = list(dict.fromkeys(rows["state"]))        # the model's state, in its order
        table = table.join(rmse.reindex(columns=[s for s in order if s in rmse]))
    return table.sort_index() if whole_store else table


def print_progress(count, stream=None):
    """A progress line on stderr: rewritten in place on a terminal, one per line otherwise."""
    stream = stream or sys.stderr
    end = "" if stream.isatty() else "\n"
    print(("\r" if end == "" else "") + count.line(), end=end, file=stream, flush=True)
