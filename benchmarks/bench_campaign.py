"""A campaign's wall time against the sum of its kernel times over the workers.

    python benchmarks/bench_campaign.py [--seeds 48] [--duration 6030] [--filters ekf,ehf,soehf]

Runs the same campaign of simulated records (``ehf.studies.campaign``) on a local Dask cluster of
1 and of 2 workers, and then with twice the records and with records of half the length
on 2 workers, each into a fresh temporary store; last, a small campaign (a quarter of the
records) on 2 workers, to show what starting and finishing cost where a campaign is short.
For each it prints:

* ``wall``: from the first task submitted to the last result stored (cluster start-up and
  kernel warm-up are reported apart, as ``start``);
* ``tasks``: the sum of the tasks' times on the workers (simulating a record, running and
  scoring every filter on it);
* ``kernel``: the sum of the filters' own times (``ehf.runs.pipeline.run_arrays``), as measured
  on the workers;
* ``overhead = wall / (kernel / workers)``: 1 would be no cost at all besides the filters;
  what is above it is simulating the records, scoring them, scheduling and storing
  (target: at most 1.5, checked on the four campaigns of the base size or larger; the
  small one is reported beside them: its last tasks leave a worker idle for a larger
  share of its wall time);
* ``of Dask = wall / (tasks / workers)``: the part of it that is scheduling and storing;
* filter-steps per second per core, from which it projects, labelled as a projection, a
  64-core node and a 10-node cluster of such nodes.

Before the campaigns it splits one task's time in this process (no Dask), the median over
the records of the best of three repeats: simulating the record, ``ehf.runs.pipeline.arrays``,
the filters (``kernel_s``) and scoring them (the rest of ``ehf.runs.pipeline.score_record``),
in ms and as a share of the filters' time: what a task adds to its filters.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ehf.studies import campaign as cmp  # noqa: E402
from ehf.runs.options import Options  # noqa: E402


def measure(seeds, duration, filters, workers):
    spec = cmp.Campaign(filters=filters, seeds=tuple(range(seeds)), duration=duration,
                        gammas=(1e-3,), options=Options())
    with tempfile.TemporaryDirectory(prefix="ehf-bench-") as tmp:
        start = time.perf_counter()
        report = cmp.run_campaign(spec, Path(tmp) / "store", workers=workers)
        total = time.perf_counter() - start
        rows = cmp.stored_rows(spec, Path(tmp) / "store")
    steps_per_run = int(duration / spec.scenarios[0][1].dt) + 1
    runs = report.progress.done
    return dict(workers=report.workers, records=seeds, duration=duration, runs=runs,
                bad=report.progress.diverged + report.progress.failed,
                start=report.start_s, wall=report.wall_s, kernel=report.kernel_s,
                run=report.run_s, overhead=report.overhead, total=total,
                steps=runs * steps_per_run,
                per_core=runs * steps_per_run / (report.wall_s * report.workers),
                stored=len(rows) // 6)


def task_split(seeds, duration, filters, repeats=3):
    """One task's time in ms, in this process: ``simulate, arrays, filters, scoring``."""
    import numpy as np
    from ehf.models.cbers2 import simulate as sim
    from ehf.runs.pipeline import score_record
    from ehf.runs.pipeline import arrays
    cmp.warm()
    options = Options(gamma=1e-3)
    best = {}
    for _ in range(repeats):
        for seed in range(seeds):
            start = time.perf_counter()
            record = sim.simulate(sim.DEFAULT, seed=seed, duration=duration)
            simulated = time.perf_counter()
            a = arrays(record)
            split = time.perf_counter()
            rows = score_record(a, filters, options, "numba", catch=True)
            scored = time.perf_counter()
            kernel = sum(r["kernel_s"] for r in rows[::6])          # six rows per filter
            for part, seconds in (("simulate", simulated - start), ("arrays", split - simulated),
                                  ("filters", kernel), ("scoring", scored - split - kernel)):
                best[part, seed] = min(best.get((part, seed), np.inf), seconds)
    return {part: 1e3 * float(np.median([best[part, s] for s in range(seeds)]))
            for part in ("simulate", "arrays", "filters", "scoring")}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=48, help="records of the base campaign")
    p.add_argument("--duration", type=float, default=6030.0, help="record length, s")
    p.add_argument("--filters", default="ekf,ehf,soehf")
    args = p.parse_args(argv)
    filters = tuple(args.filters.split(","))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
          f"{platform.release()}, Python {platform.python_version()}, {platform.processor() or '?'}")
    import dask
    import distributed
    import numba
    import pyarrow
    print(f"dask {dask.__version__}, distributed {distributed.__version__}, "
          f"pyarrow {pyarrow.__version__}, numba {numba.__version__}")
    print(f"campaign: {args.seeds} records x {len(filters)} filters ({','.join(filters)}), "
          f"gamma 1e-3, records of {args.duration:g} s at 2 Hz\n")
    split = task_split(min(args.seeds, 12), args.duration, filters)
    besides = split["simulate"] + split["arrays"] + split["scoring"]
    print("one task in process, ms (median over the records of the best of 3): "
          + ", ".join(f"{part} {ms:.1f}" for part, ms in split.items())
          + f"; besides the filters {besides:.1f} ms = {besides / split['filters']:.2f} of them\n")
    cases = [(args.seeds, args.duration, 1), (args.seeds, args.duration, 2),
             (2 * args.seeds, args.duration, 2), (args.seeds, args.duration / 2, 2),
             (max(1, args.seeds // 4), args.duration, 2)]
    head = (f"{'workers':>7} {'records':>7} {'length s':>8} {'runs':>5} {'start s':>7} "
            f"{'wall s':>7} {'tasks s':>7} {'kernel s':>8} {'overhead':>8} {'of Dask':>7} "
            f"{'steps/s/core':>12}")
    print(head)
    results = []
    for seeds, duration, workers in cases:
        r = measure(seeds, duration, filters, workers)
        results.append(r)
        assert r["stored"] == r["runs"], r
        print(f"{r['workers']:>7} {r['records']:>7} {r['duration']:>8.0f} {r['runs']:>5} "
              f"{r['start']:>7.2f} {r['wall']:>7.2f} {r['run']:>7.2f} {r['kernel']:>8.2f} {r['overhead']:>8.2f} "
              f"{r['wall'] / (r['run'] / r['workers']):>7.2f} {r['per_core']:>12,.0f}", flush=True)
    base, small = results[:4], results[4]
    worst = max(r["overhead"] for r in base)
    print(f"\noverhead target wall / (kernel / workers) <= 1.5, campaigns of {args.seeds} records "
          f"or more: worst {worst:.2f} ({'met' if worst <= 1.5 else 'NOT met'}); the small "
          f"campaign of {small['records']} records: {small['overhead']:.2f}")
    dask_worst = max(r["wall"] / (r["run"] / r["workers"]) for r in base)
    print(f"of which Dask and the store (wall / (tasks / workers), the tasks simulating and scoring "
          f"their records besides the filters): worst {dask_worst:.2f}; the small campaign: "
          f"{small['wall'] / (small['run'] / small['workers']):.2f}")
    one, two = results[0], results[1]
    print(f"speed-up 1 -> 2 workers: {one['wall'] / two['wall']:.2f}x "
          f"(wall {one['wall']:.2f} s -> {two['wall']:.2f} s)")
    print(f"twice the records: wall x{results[2]['wall'] / two['wall']:.2f}; "
          f"half the record length: wall x{results[3]['wall'] / two['wall']:.2f}")
    per_core = two["per_core"]
    runs_per_core = two["runs"] / (two["wall"] * two["workers"])
    print("\nPROJECTION (not measured): the per-core throughput of the 2-worker run above, "
          "times the cores,\nassuming the overhead ratio stays as measured and the scheduler "
          "keeps up (each Dask task holds\nabout 0.2 s of filters, ehf.studies.campaign.TASK_STEPS):")
    for label, cores in (("one 64-core node", 64), ("10 nodes of 64 cores", 640)):
        rate = per_core * cores
        campaign = 10_000 * len(filters) * 5        # records x filters x gamma values
        print(f"  {label:>22}: {rate:,.0f} filter-steps/s, {runs_per_core * cores:,.0f} runs/s; "
              f"10,000 records x {len(filters)} filters x 5 gammas of this length in "
              f"{campaign / (runs_per_core * cores) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
