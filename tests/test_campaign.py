"""Campaigns on Dask: the store, resuming, faults (a killed worker, a killed campaign).

The cluster tests share one two-worker LocalCluster on 127.0.0.1 (one of them kills a
worker, which its nanny restarts); the SIGKILL test runs ``python -m ehf campaign`` in a
subprocess, and the teardown test starts and stops a cluster of its own.
"""

import contextlib
import dataclasses
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pytest

from ehf.models.cbers2 import simulate as sim
from ehf.studies import campaign as cmp, montecarlo as mcm
from ehf.runs.options import Options
from ehf.studies.store import COLUMNS, KEY, VOLATILE, Store, StoreError

ROOT = Path(__file__).resolve().parents[1]
#: Short records keep the cluster tests cheap: 600 steps each.
DURATION = 300.0


def small(seeds=range(6), filters=("ekf", "soehf"), **kw):
    return cmp.Campaign(filters=filters, seeds=tuple(seeds), gammas=(1e-3,), duration=DURATION,
                        **kw)


def raw(store):
    """Every row of every part, without the read-side deduplication."""
    store = store if isinstance(store, Store) else Store(store)
    return pd.concat([pd.read_parquet(p) for p in store.part_paths()], ignore_index=True)


def assert_each_run_once(store, campaign):
    rows = raw(store)
    per_run = rows.groupby(list(KEY)).size()
    assert (per_run == 6).all(), per_run[per_run != 6]      # six states, one part, once
    assert set(per_run.index) == set(campaign.keys())


def comparable(rows):
    return rows.drop(columns=list(VOLATILE)).sort_values([*KEY, "state"]).reset_index(drop=True)


# ---------------------------------------------------------------- without a cluster

def test_a_campaign_in_process_stores_what_the_threads_of_run_here_compute(tmp_path):
    """scheduler=IN_PROCESS: the same tasks, store and resumption as on a cluster, on
    threads here; the rows are those of ehf.studies.plan.run_here."""
    spec = small(seeds=range(3))
    report = cmp.run_campaign(spec, tmp_path / "st", scheduler=cmp.IN_PROCESS, workers=2)
    assert report.progress.done == len(spec.keys()) and report.workers == 2
    assert_each_run_once(tmp_path / "st", spec)
    here = cmp.plan.run_here(spec, workers=2)
    pd.testing.assert_frame_equal(comparable(Store(tmp_path / "st").read()),
                                  comparable(here[list(COLUMNS)]), check_dtype=False)
    again = cmp.run_campaign(spec, tmp_path / "st", scheduler=cmp.IN_PROCESS)
    assert again.progress.done == 0                              # resumed: nothing left


def test_the_command_runs_in_process_when_asked(tmp_path):
    done = subprocess.run([sys.executable, "-m", "ehf", "campaign", "--store", "st", "--seeds",
                           "2", "--duration", "60", "--filters", "ekf", "--in-process"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "on threads in this process" in done.stderr and "Dask cluster" not in done.stderr
    assert "2 runs in" in done.stdout and "thread(s)" in done.stdout
    assert len(Store(tmp_path / "st").read()) == 2 * 6


def test_the_command_says_when_a_local_cluster_does_not_pay_off():
    """The filters' work per worker against a local cluster's start: a handful of short
    records is far below it, a campaign of many orbit-long records far above."""
    pays, seconds = cmp.cluster_pays_off(small(seeds=range(3)), workers=2)
    assert not pays and 0 < seconds < cmp.CLUSTER_START_SECONDS
    big = cmp.Campaign(filters=("ekf", "ehf", "soehf"), seeds=tuple(range(200)))
    pays, seconds = cmp.cluster_pays_off(big, workers=2)
    assert pays and seconds > cmp.CLUSTER_START_SECONDS


def test_the_dashboard_address_is_told_where_the_cluster_has_one():
    class Client:
        def __init__(self, services, fails=False):
            self.services, self.fails = services, fails
            self.dashboard_link = "http://127.0.0.1:8787/status"

        def scheduler_info(self, n_workers=0):
            if self.fails:
                raise OSError("gone")
            return {"services": self.services}

    assert cmp.dashboard(Client({"dashboard": 8787})) == "http://127.0.0.1:8787/status"
    assert cmp.dashboard(Client({})) is None                        # no bokeh
    assert cmp.dashboard(Client({}, fails=True)) is None            # never a reason to fail


def fake_rows(config, seed, rmse):
    task = small().tasks()[0]
    rows = cmp.failed_rows(task, "x")
    return [dict(r, config=config, seed=seed, rmse=rmse, status="ok", error="")
            for r in rows if r["filter"] == "ekf"]


def test_store_round_trip_dedupe_and_refusals(tmp_path):
    store = Store(tmp_path / "s")
    assert store.read().empty and store.keys() == set()
    store.append(fake_rows("a", 1, 1.0) + fake_rows("a", 2, 2.0))
    store.append(fake_rows("a", 1, 9.0))         # the same run again, as two writers might
    (store.parts / ".part-0-half.parquet.tmp").write_bytes(b"PAR1 half written")
    got = store.read()
    assert list(got.columns) == list(COLUMNS)
    assert store.keys() == {("a", 1), ("a", 2)}
    assert len(raw(store)) == 18 and len(got) == 12  # the duplicate is in a part, never read
    assert got.query("seed == 1")["rmse"].eq(1.0).all()   # the first part wins
    assert store.compact() == 2 and len(store.part_paths()) == 1
    pd.testing.assert_frame_equal(store.read(), got)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not an ehf campaign store"):
        Store(tmp_path / "other")
    short = [dict(r) for r in fake_rows("b", 3, 1.0)]
    del short[2]["rmse"]
    with pytest.raises(ValueError, match=r"lack the store columns \['rmse'\]"):
        store.append(short)                              # a dict without a column
    assert ("b", 3) not in store.keys()


def test_campaign_keys_and_checks():
    c = cmp.Campaign(scenarios=("default", "stress"), filters=("ekf", "ehf"), seeds=(1, 2),
                     gammas=(1e-3, 1e-2), S_bars=("identity", "si"), duration=DURATION)
    keys = c.keys()
    assert len(keys) == len(set(keys)) == 2 * 2 * 2 * 2 * 2
    assert keys == c.keys()                       # stable, so a re-run finds them
    assert {k[0] for k in small(filters=("ekf",)).keys()} < {k[0] for k in small().keys()}
    for bad in (dict(scenarios=("nope",)), dict(seeds=(1, 1)), dict(seeds=(1.5,)),
                dict(duration=-1.0), dict(gammas=(-1.0,)), dict(filters=("kf",))):
        with pytest.raises(ValueError):
            cmp.Campaign(**bad)
    # A repeated value names the same runs: they are sent once, and those stored not at all.
    twice = cmp.Campaign(filters=("ekf", "ehf"), seeds=(1, 2), gammas=(1e-3, 1e-3, 1e-2))
    assert len(twice.tasks()) == 6 and len(twice.keys()) == 8
    todo = cmp.pending(twice.tasks(), done={twice.keys()[0]})
    sent = [k for t in todo for k in t.keys()]
    assert len(sent) == len(set(sent)) == 7 and twice.keys()[0] not in sent
    with pytest.raises(ValueError, match="given twice"):
        cmp.Campaign(gammas=(1e-3,), grid=(("gamma", (1e-2,)),))
    assert cmp.parse_seeds("3") == (0, 1, 2) and cmp.parse_seeds("5:8") == (5, 6, 7)
    with pytest.raises(ValueError):
        cmp.parse_seeds("8:5")


def test_runs_are_cut_into_tasks_of_several_records_each_once_in_order():
    one_orbit = cmp.Campaign(filters=("ekf", "ehf", "soehf"), seeds=range(48), duration=6030.0)
    tasks = one_orbit.tasks()
    for workers in (1, 2, 16):
        groups = cmp.in_tasks(tasks, workers)
        assert [t for g in groups for t in g] == tasks                  # each once, in order
        assert len(groups) >= min(len(tasks), cmp.TASKS_PER_WORKER * workers)
    steps = 3 * 12061                                   # a one-orbit record, three filters
    sizes = {len(g) for g in cmp.in_tasks(tasks, 1)}
    assert sizes == {-(-cmp.TASK_STEPS // steps)}       # enough records to fill a task
    assert [len(g) for g in cmp.in_tasks(tasks[:3], 2)] == [1, 1, 1]   # short: one each


def test_a_run_that_raises_or_diverges_is_recorded():
    broken = dataclasses.replace(sim.DEFAULT, dt=-1.0)       # simulate() refuses it
    rows = cmp.run_task(cmp.Campaign(scenarios=(broken,), filters=("ekf",), seeds=(1,),
                                     duration=DURATION).tasks()[0])
    assert len(rows) == 6 and {r["status"] for r in rows} == {"failed"}
    assert rows[0]["error"].startswith("ValueError: need dt > 0")
    assert rows[0]["scenario"] == "custom"
    stops = cmp.run_task(cmp.Campaign(seeds=(1,), filters=("ekf", "ehf"), duration=DURATION,
                                      options=Options(infeasible="raise")).tasks()[0])
    status = {r["filter"]: r["status"] for r in stops}
    assert status == {"ekf": "ok", "ehf": "diverged"}
    assert "ehf stopped at step" in next(r["error"] for r in stops if r["filter"] == "ehf")
    assert all(np.isnan(r["rmse"]) for r in stops if r["filter"] == "ehf")


def test_campaign_command_errors_are_one_line_exit_1(tmp_path, capsys):
    from ehf.apps import cli
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("not a store")
    spec = tmp_path / "bad.toml"
    spec.write_text('store = "x"\ngama = [1e-3]\n')
    not_a_number = tmp_path / "nan.toml"
    not_a_number.write_text(f'store = "{tmp_path / "s"}"\ngamma = ["abc"]\n')
    for argv, message in ((["--seeds", "3"], "needs --store"),
                          (["--store", str(tmp_path / "mine")], "not an ehf campaign store"),
                          (["--store", str(tmp_path / "s"), "--seeds", "5:2"], "names no seed"),
                          (["--store", str(tmp_path / "s"), "--scenario", "moon"], "scenario"),
                          (["--spec", str(spec)], "unknown keys ['gama']"),
                          (["--store", str(tmp_path / "s"), "--seeds", "10000000"],
                           "a campaign of 10,000,000 records is more than one campaign plans"),
                          (["--store", str(tmp_path / "s"), "--seeds", "60000",
                            "--scenario", "default", "stress"], "120,000 records"),
                          (["--spec", str(not_a_number)],
                           f"{not_a_number}: gamma: 'abc' is not a number")):
        assert cli.main(["campaign", *argv]) == 1
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "s").exists()


def test_a_campaign_plans_at_most_max_records_at_once_and_says_how_to_split():
    import time as clock
    start = clock.perf_counter()
    with pytest.raises(ValueError, match=r"run its seeds in ranges \(--seeds A:B\)"):
        cmp.parse_seeds("10000000")
    with pytest.raises(ValueError, match="200,000 records"):
        cmp.Campaign(seeds=range(100_000), gammas=(1e-3, 1e-2))
    assert clock.perf_counter() - start < 5       # refused before anything is built
    from ehf.studies import plan
    assert len(cmp.parse_seeds(str(plan.MAX_RECORDS))) == plan.MAX_RECORDS


def test_a_store_that_cannot_be_written_or_is_another_versions_is_refused_at_once(
        tmp_path, monkeypatch, capsys):
    import json
    from ehf.apps import cli
    from ehf.studies import store as store_mod

    old = tmp_path / "old"
    Store(old).prepare()
    marker = old / store_mod.MARKER
    marker.write_text(json.dumps({"format": store_mod.FORMAT, "ehf": "0.0.1"}))
    with pytest.raises(StoreError, match=r"written by ehf 0.0.1; this is ehf .*give a new folder"):
        Store(old).prepare()
    marker.write_text(json.dumps({"format": store_mod.FORMAT}))      # before versions
    with pytest.raises(StoreError, match="written by an earlier ehf"):
        Store(old).prepare()
    assert Store(old).read().empty                                 # reading still works
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.geteuid() == 0:              # root writes anywhere: the folder refuses as it would
        import errno

        def refuse(self, *a, **k):
            raise PermissionError(errno.EACCES, "Permission denied", str(self))
        monkeypatch.setattr(Path, "mkdir", refuse)
    start = time.perf_counter()
    assert cli.main(["campaign", "--store", str(locked / "s"), "--seeds", "2"]) == 1
    assert time.perf_counter() - start < 10                        # before any cluster
    err = capsys.readouterr().err
    assert "cannot write the store here (Permission denied)" in err and err.count("\n") == 1


# ---------------------------------------------------------------- on a cluster

@pytest.fixture(scope="module")
def cluster():
    with cmp.connect(workers=2) as client:
        yield client


def listening(processes):
    out = []
    for p in processes:
        try:
            out += [c.laddr.ip for c in p.net_connections(kind="inet")
                    if c.status == psutil.CONN_LISTEN]
        except psutil.NoSuchProcess:
            pass
    return out


def address(client):
    return client.scheduler_info()["address"]


def workers_of(client):
    return [psutil.Process(pid) for pid in client.run(os.getpid).values()]


@pytest.mark.slow
def test_cluster_listens_on_localhost_only(cluster):
    procs = [psutil.Process()] + psutil.Process().children(recursive=True)
    ips = listening(procs)
    assert len(workers_of(cluster)) == 2
    assert len(ips) >= 3 and set(ips) == {"127.0.0.1"}, ips   # scheduler, nannies, workers


@pytest.mark.slow
def test_local_workers_keep_the_default_malloc_trimming(cluster):
    """Dask's MALLOC_TRIM_THRESHOLD_ made simulating and scoring 1.4x slower on a worker
    (ehf.studies.campaign.DROPPED_ENVIRON); the rest of its worker environment is kept."""
    environ = cluster.run(lambda: dict(os.environ))
    assert len(environ) == 2
    for env in environ.values():
        assert "MALLOC_TRIM_THRESHOLD_" not in env
        assert env.get("OMP_NUM_THREADS") == "1"          # Dask's other settings stay


@pytest.mark.slow
def test_resume_skips_stored_runs_and_records_failures(cluster, tmp_path):
    where = address(cluster)
    store = tmp_path / "store"
    first = cmp.run_campaign(small(seeds=range(3)), store, scheduler=where)
    assert (first.progress.stored, first.progress.done) == (0, 6)
    broken = dataclasses.replace(sim.DEFAULT, dt=-1.0)
    whole = small(scenarios=("default", broken))
    again = cmp.run_campaign(whole, store, scheduler=where)
    assert (again.progress.stored, again.progress.done, again.progress.failed) == (6, 18, 12)
    assert_each_run_once(store, whole)
    assert cmp.run_campaign(whole, store, scheduler=where).progress.done == 0
    table = cmp.summary(cmp.stored_rows(whole, store))
    assert table["runs"].eq(6).all() and table["failed"].tolist() == [0, 0, 6, 6]
    # The campaign path of the Monte Carlo gives the in-process numbers, to the bit.
    here = mcm.monte_carlo(3, filters=("ekf", "soehf"), options=Options(gamma=1e-3),
                           duration=DURATION, base_seed=0)
    there = mcm.monte_carlo(3, filters=("ekf", "soehf"), options=Options(gamma=1e-3),
                            duration=DURATION, base_seed=0, scheduler=where, store=store)
    pd.testing.assert_frame_equal(here, there, check_exact=True)


@pytest.mark.slow
def test_campaign_command_with_a_spec_file_on_a_scheduler(cluster, tmp_path, capsys):
    from ehf.apps import cli
    spec = tmp_path / "c.toml"
    spec.write_text(f'store = "{tmp_path / "s"}"\nscenario = ["default"]\nfilters = "ekf,ehf"\n'
                    f'gamma = [1e-3, 0.3333333333333333]\nseeds = "7:9"\nduration = {DURATION}\n'
                    f'infeasible = ["raise"]\n[options]\neta = 0.9\n')
    assert cli.main(["campaign", "--spec", str(spec), "--scheduler", address(cluster),
                     "--quiet"]) == 3          # the EHF at gamma = 1/3 stops under "raise"
    table = cmp.summary(tmp_path / "s")
    assert table["runs"].eq(2).all() and len(table) == 4
    assert table.xs("ehf", level="filter")["diverged"].tolist() == [0, 2]
    out = capsys.readouterr().out
    assert "runs per configuration" in out
    # Issue 23 item 11: the last line reports the wall time of the whole command.
    assert re.search(r"^8 runs in [\d.]+ s wall time \([\d.]+ s starting .*, [\d.]+ s running",
                     out.splitlines()[-1]), out
    assert cli.main(["campaign", "--spec", str(spec), "--scheduler", address(cluster),
                     "--quiet"]) == 3
    assert re.search(r"nothing to run: all 8 runs were in the store; [\d.]+ s wall time",
                     capsys.readouterr().out)


@pytest.mark.slow
def test_sweep_and_policy_study_on_a_scheduler_give_the_same_numbers(cluster):
    where = address(cluster)
    here = mcm.gamma_sweep([1e-4, 1e-1], n_runs=2, duration=DURATION)
    pd.testing.assert_frame_equal(
        here, mcm.gamma_sweep([1e-4, 1e-1], n_runs=2, duration=DURATION, scheduler=where),
        check_exact=True)
    kw = dict(policies=("guard", "ekf"), scenarios=("default",), n_runs=1, filters=("ehf",))
    pd.testing.assert_frame_equal(mcm.policy_study(**kw),
                                  mcm.policy_study(**kw, scheduler=where), check_exact=True)


@pytest.mark.slow
def test_killed_worker_every_run_exactly_once(cluster, tmp_path):
    store = tmp_path / "store"
    campaign = small(seeds=range(100, 130))
    victim = workers_of(cluster)[0]

    def kill_when_started():
        while not any((store / "parts").glob("part-*.parquet")):
            time.sleep(0.01)
        victim.kill()

    killer = threading.Thread(target=kill_when_started, daemon=True)
    killer.start()
    said = []
    report = cmp.run_campaign(campaign, store, scheduler=address(cluster), say=said.append)
    killer.join(5)
    assert not victim.is_running()
    assert report.progress.done == 60 and report.progress.failed == 0
    # Issue 23 item 11: the worker that died (and was restarted) is reported.
    assert report.replaced >= 1
    assert any("worker(s) left the cluster" in line for line in said), said
    assert_each_run_once(store, campaign)
    cluster.wait_for_workers(2, timeout=60)      # its nanny restarted it, for the next tests


def campaign_cli(store, scheduler, *extra):
    return [sys.executable, "-m", "ehf", "campaign", "--store", str(store), "--seeds", "24",
            "--duration", str(DURATION), "--filters", "ekf,soehf", "--gamma", "1e-3",
            "--scheduler", scheduler, *extra]


@pytest.mark.slow
def test_sigkill_then_resume_gives_the_uninterrupted_store(cluster, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    store = tmp_path / "killed"
    # The campaign process dies; the cluster it used lives on (a LocalCluster of its own
    # would die with it: test_local_cluster_teardown_leaves_no_worker covers those).
    proc = subprocess.Popen(campaign_cli(store, address(cluster), "--quiet"), cwd=ROOT, env=env,
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while len(Store(store).part_paths()) < 2 and proc.poll() is None:
            assert time.monotonic() < deadline, "no part written in 60 s"
            time.sleep(0.005)
    finally:
        with contextlib.suppress(ProcessLookupError):     # (gone already: a failure below)
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()
    half = len(Store(store).keys())
    assert 0 < half < 48, half
    done = subprocess.run(campaign_cli(store, address(cluster)), cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"({48 - half} now, {half} stored before)" in done.stderr
    campaign = small(seeds=range(24))
    assert_each_run_once(store, campaign)
    whole = tmp_path / "whole"
    cmp.run_campaign(campaign, whole, scheduler=address(cluster))
    pd.testing.assert_frame_equal(comparable(Store(store).read()),
                                  comparable(Store(whole).read()), check_exact=True)


@pytest.mark.slow
def test_sigterm_stops_a_campaign_as_ctrl_c_does(tmp_path):
    """``kill`` or a batch scheduler's SIGTERM: the campaign stops with its store whole, its
    local cluster torn down (no worker left, no leaked semaphores), exit 143."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    store = tmp_path / "s"
    cmd = [a for a in campaign_cli(store, "x") if a not in ("--scheduler", "x")]
    proc = subprocess.Popen(cmd + ["--workers", "2", "--quiet"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while len(Store(store).part_paths()) < 1 and proc.poll() is None:
            assert time.monotonic() < deadline, "no part written in 120 s"
            time.sleep(0.01)
        assert proc.poll() is None, proc.stderr.read().decode()
        children = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=60)[1].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, err
    assert "stopped by SIGTERM" in err and "leaked" not in err and "Traceback" not in err, err
    gone, alive = psutil.wait_procs(children, timeout=10)
    assert alive == [], alive
    assert 0 < len(Store(store).keys()) < 48


@pytest.mark.slow
def test_local_cluster_teardown_leaves_no_worker(tmp_path):
    def workers():
        return [p for p in psutil.Process().children(recursive=True)
                if p.is_running() and "resource_tracker" not in " ".join(p.cmdline())]

    before = {p.pid for p in workers()}
    seen, said = [], []
    report = cmp.run_campaign(small(seeds=range(2), filters=("ekf",)), tmp_path / "s",
                              workers=2, progress=lambda c: seen.append(
                                  {p.pid for p in workers()} - before), say=said.append)
    assert report.workers == 2 and report.progress.done == 2
    # Issue 23 item 11: start-up says what it does, and where the dashboard is if any.
    assert said[0] == "starting a local Dask cluster of 2 worker process(es) on 127.0.0.1"
    assert re.fullmatch(r"cluster up in [\d.]+ s; (dashboard: http://127\.0\.0\.1:\d+/\S*|"
                        r"no dashboard \(it needs bokeh\))", said[1]), said
    assert any("compiled filters" in line or "compiling" in line for line in said), said
    assert seen and len(seen[0]) >= 2                 # the workers (and nannies) existed
    time.sleep(0.5)
    assert {p.pid for p in workers()} - before == set()


def test_a_cbers2_configuration_keeps_the_key_its_stores_were_written_with():
    """The key of a configuration names its runs in a store, so a store written before
    models had names (ehf 0.1.0 of 2026-12-17, before issue 20) must resume, not run again.
    The literal is that version's key of the default EKF configuration, computed then."""
    from ehf.models.cbers2 import simulate as sim
    from ehf.runs.options import Options
    from ehf.studies import plan
    assert plan.config_key(sim.DEFAULT, "ekf", Options(), "numba") == "f7f5e62e3fbda011"
    other = plan.config_key(plan.ModelScenario("pendulum", 30.0, 601), "ekf",
                            Options(model_name="pendulum"), "numba")
    assert other != "f7f5e62e3fbda011"
