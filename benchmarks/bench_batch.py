"""Benchmark: the batched kernel (ehf.studies.batch.run_batch) against FilterPy and the per-record path.

    pip install -r benchmarks/requirements.txt     # FilterPy, for benchmarking only
    python benchmarks/bench_batch.py               # about a minute
    python benchmarks/bench_batch.py --quick       # well under a minute, no Dask campaign

In one run, on simulated records (``ehf.models.cbers2.simulate``), it prints markdown tables of:

1. filter-steps per second per core of FilterPy's ``ExtendedKalmanFilter``
   (``bench_filters.filterpy_ekf``), of the per-record compiled path
   (``ehf.runs.pipeline.run_arrays(..., engine="numba")``) and of ``run_batch`` on 1 and 2
   threads, for the EKF, EHF and SOEHF, with the ratio to FilterPy measured in the same run;
2. how the batch's cost scales with the number of records, their length and the threads,
   and (not with ``--quick``) a campaign of 48 records on a Dask LocalCluster of 1 and 2 workers
   (``bench_campaign.measure``: wall time against the kernel time per worker);
3. a projection, labelled as such, for a 64-core node and ten of them.

A filter-step is one step of a record (one sample) for one filter. Times are the median of
rounds in which every case runs once (so that a machine whose speed drifts slows all
alike); "per core" divides by the threads used, and the CPU column is the process's CPU
time per filter-step, which another job on a shared machine does not inflate as it does
the wall time. Nothing here is a test; nothing asserts a time.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_filters import filterpy_ekf  # noqa: E402

from ehf.studies import batch  # noqa: E402
from ehf.models import cbers2
from ehf.runs.options import Options  # noqa: E402
from ehf.runs.pipeline import arrays, run_arrays  # noqa: E402
from ehf.models.cbers2.simulate import simulate  # noqa: E402
from ehf.models.cbers2.tuning import default_tuning  # noqa: E402

FILTERS = ("ekf", "ehf", "soehf")
OPTIONS = Options(gamma=1e-3)   # Eq. 15 holds at every step of these records: no stop, no bound


def records(count, duration, first_seed=0):
    return [arrays(simulate(duration=duration, seed=first_seed + i)) for i in range(count)]


def steps_of(recs):
    return sum(len(a.t) for a in recs)


def configurations(filters, dt):
    return [(OPTIONS.parameters(f, dt), OPTIONS.initial_state()) for f in filters]


def per_record(recs, filters):
    return lambda: [run_arrays(a, f, OPTIONS, engine="numba") for a in recs for f in filters]


def batched(recs, filters, workers):
    model, cfg = OPTIONS.model(), configurations(filters, recs[0].dt_nominal)
    return lambda: batch.run_batch(model, recs, cfg, workers=workers)


def rounds(cases, repeats):
    """Run every case once per round, ``repeats`` rounds; label -> (wall times, CPU times)."""
    out = {label: ([], []) for label in cases}
    for _ in range(repeats):
        for label, fn in cases.items():
            wall, cpu = time.perf_counter(), time.process_time()
            fn()
            out[label][0].append(time.perf_counter() - wall)
            out[label][1].append(time.process_time() - cpu)
    return out


def machine():
    import numba
    import numpy
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (f"machine: {platform.platform()}, {platform.machine()} {platform.processor() or ''}"
            f", {os.cpu_count()} cores (load average {load}); Python "
            f"{platform.python_version()}, numpy {numpy.__version__}, numba {numba.__version__}")


def throughput(recs, fp_record, repeats):
    """Section 1: one row per path and filter; returns the rows as dicts."""
    P0, Q, R = default_tuning(recs[0].dt_nominal)
    model = cbers2.model()
    cases = {("FilterPy EKF", "ekf", 1): (lambda: filterpy_ekf(model, fp_record, P0, Q, R),
                                          len(fp_record.t))}
    N = steps_of(recs)
    for f in FILTERS:
        cases[("per-record (numba)", f, 1)] = (per_record(recs, (f,)), N)
    for workers in (1, 2):
        for f in FILTERS:
            cases[(f"run_batch, {workers} thread{'s' * (workers > 1)}", f, workers)] = (
                batched(recs, (f,), workers), N)
    times = rounds({k: fn for k, (fn, _) in cases.items()}, repeats)
    rows = []
    for (path, f, threads), (_, steps) in cases.items():
        wall, cpu = times[(path, f, threads)]
        rows.append(dict(path=path, filter=f, threads=threads, steps=steps,
                         wall=statistics.median(wall), best=min(wall),
                         cpu=statistics.median(cpu)))
    for r in rows:
        r["per_core"] = r["steps"] / (r["wall"] * r["threads"])
    print(f"\n### 1. Filter-steps per second per core (median of {repeats} interleaved rounds)\n")
    print(f"FilterPy on one {fp_record.t[-1]:.0f} s record ({rows[0]['steps']} steps); the "
          f"others on {len(recs)} records of {recs[0].t[-1]:.0f} s ({N} steps per filter).\n")
    print("| path | filter | threads | µs per filter-step (median) | fastest | CPU µs per "
          "filter-step | filter-steps/s per core | per core vs FilterPy |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        us = r["wall"] / r["steps"] * 1e6
        print(f"| {r['path']} | {r['filter'].upper()} | {r['threads']} | {us:.2f} | "
              f"{r['best'] / r['steps'] * 1e6:.2f} | {r['cpu'] / r['steps'] * 1e6:.2f} | "
              f"{r['per_core']:,.0f} | {r['per_core'] / rows[0]['per_core']:.0f}x |")
    return rows


def scaling(quick, repeats):
    """Section 2: the batch's cost against records, record length and threads."""
    counts = (2, 8) if quick else (2, 8, 32)
    lengths = (600.0, 2400.0) if quick else (1500.0, 6000.0)
    print(f"\n### 2. Scaling (EKF + EHF + SOEHF on every record; median of {repeats} "
          "interleaved rounds)\n")
    print(f"**Number of records** ({lengths[0]:.0f} s each; one run_batch call, 1 thread, "
          "beside the per-record path)\n")
    print("| records | runs | filter-steps | run_batch s | µs per filter-step | "
          "per-record path s | µs per filter-step |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    pool = records(max(counts), lengths[0])
    for c in counts:
        recs = pool[:c]
        N = steps_of(recs) * len(FILTERS)
        t = rounds({"batch": batched(recs, FILTERS, 1), "per": per_record(recs, FILTERS)},
                   repeats)
        b, p = (statistics.median(t[k][0]) for k in ("batch", "per"))
        print(f"| {c} | {c * len(FILTERS)} | {N:,} | {b:.3f} | {b / N * 1e6:.2f} | {p:.3f} | "
              f"{p / N * 1e6:.2f} |")

    print("\n**Record length** (8 records; one run_batch call, 1 thread)\n")
    print("| record length s | steps per record | run_batch s | µs per filter-step |")
    print("|---:|---:|---:|---:|")
    for length in lengths:
        recs = pool[:8] if length == lengths[0] else records(8, length)
        N = steps_of(recs) * len(FILTERS)
        b = statistics.median(rounds({"b": batched(recs, FILTERS, 1)}, repeats)["b"][0])
        print(f"| {length:.0f} | {len(recs[0].t)} | {b:.3f} | {b / N * 1e6:.2f} |")

    recs = pool
    N = steps_of(recs) * len(FILTERS)
    t = rounds({w: batched(recs, FILTERS, w) for w in (1, 2)}, repeats)
    print(f"\n**Threads** ({len(recs)} records of {lengths[0]:.0f} s, {N:,} filter-steps; one "
          "run_batch call)\n")
    print("| threads | wall s | speed-up | CPU s | cores used (CPU / wall) | filter-steps/s | "
          "filter-steps/s per core | filter-steps per CPU-second |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    one = statistics.median(t[1][0])
    for w in (1, 2):
        wall, cpu = statistics.median(t[w][0]), statistics.median(t[w][1])
        print(f"| {w} | {wall:.3f} | {one / wall:.2f}x | {cpu:.3f} | {cpu / wall:.2f} | "
              f"{N / wall:,.0f} | {N / wall / w:,.0f} | {N / cpu:,.0f} |")
    print("\n(cores used below the threads: another job held the other core; the CPU-second "
          "rate is what a core does when it is there)")
    return dict(speedup=one / wall, cores_used=cpu / wall, per_cpu_second=N / cpu)


def dask_campaigns(seeds, duration):
    """Section 2, continued: a campaign on 1 and 2 local Dask workers (its overhead:
    benchmarks/bench_campaign.py)."""
    from bench_campaign import measure
    print(f"\n**Dask LocalCluster campaign** ({seeds} records of {duration:.0f} s x EKF, EHF, "
          "SOEHF, gamma 1e-3, through ehf.studies.campaign; each task runs its filters on the "
          "per-record path)\n")
    print("| workers | runs | start s | wall s | sum of kernel s | kernel s / workers | "
          "wall / (kernel / workers) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    out = []
    for workers in (1, 2):
        r = measure(seeds, duration, FILTERS, workers)
        out.append(r)
        print(f"| {r['workers']} | {r['runs']} | {r['start']:.1f} | {r['wall']:.2f} | "
              f"{r['kernel']:.2f} | {r['kernel'] / r['workers']:.2f} | {r['overhead']:.2f} |")
    return out


def projection(rows, threads, campaigns):
    per_core = next(r["per_core"] for r in rows
                    if r["path"] == "run_batch, 1 thread" and r["filter"] == "soehf")
    fp = rows[0]["per_core"]
    overhead = max((c["overhead"] for c in campaigns), default=float("nan"))
    steps = 10_000 * 12_061 * len(FILTERS) * 5          # records x one orbit x filters x gammas
    print("\n### 3. PROJECTION, not a measurement\n")
    print(f"The measured per-core rate of run_batch (SOEHF, the costliest, 1 thread: "
          f"{per_core:,.0f} filter-steps/s; FilterPy's EKF {fp:,.0f}) times the cores, for a "
          f"campaign of 10,000 one-orbit records (12,061 steps) x 3 filters x 5 gammas "
          f"({steps:.2e} filter-steps). It assumes the runs scale with the cores, as they "
          "share nothing but the read-only records; on this shared 2-core machine 2 threads "
          f"ran {threads['speedup']:.2f}x faster than 1 on {threads['cores_used']:.2f} cores' "
          "worth of CPU, and the mix of filters did "
          f"{threads['per_cpu_second']:,.0f} filter-steps per CPU-second on 2 threads. "
          "\"With Dask's overhead\" multiplies the time by the worst wall / (kernel / "
          f"workers) of the campaigns above ({overhead:.2f}; NaN with --quick), whose tasks "
          "also simulate and score each record.\n")
    print("| cluster | cores | filter-steps/s | campaign | with Dask's overhead | FilterPy's "
          "EKF on the same cores |")
    print("|---|---:|---:|---:|---:|---:|")
    for label, cores in (("one 64-core node", 64), ("10 nodes x 64 cores", 640)):
        rate = per_core * cores
        print(f"| {label} | {cores} | {rate:,.0f} | {steps / rate / 60:.1f} min | "
              f"{steps / rate * overhead / 60:.1f} min | {steps / (fp * cores) / 60:.1f} min |")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="fewer and shorter records, fewer rounds, no Dask campaign")
    args = p.parse_args(argv)
    repeats = 3 if args.quick else 5
    print(machine())
    print("(a shared machine: another job may be using its cores; see the load average and "
          "the CPU columns)")

    start = time.perf_counter()
    warm = records(2, 60.0)
    for f in FILTERS:                     # compile, or load numba's cache, before timing
        run_arrays(warm[0], f, OPTIONS, engine="numba")
    batched(warm, FILTERS, 2)()
    print(f"kernels loaded (or compiled) in {time.perf_counter() - start:.1f} s")

    recs = records(4 if args.quick else 8, 600.0 if args.quick else 1500.0, first_seed=100)
    fp_record = records(1, 300.0 if args.quick else 600.0, first_seed=200)[0]
    rows = throughput(recs, fp_record, repeats)
    threads = scaling(args.quick, repeats)
    campaigns = [] if args.quick else dask_campaigns(48, 1500.0)
    projection(rows, threads, campaigns)
    print(f"\nload average at the end: {', '.join(f'{v:.1f}' for v in os.getloadavg())}; "
          f"whole benchmark {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
