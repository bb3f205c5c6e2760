"""Benchmark: ehf's filters against FilterPy's EKF and a plain numpy EKF, in one run.

    pip install -r benchmarks/requirements.txt     # FilterPy, for benchmarking only
    python benchmarks/bench_filters.py             # about a minute and a half
    python benchmarks/bench_filters.py --quick     # fewer repeats, no 24-hour record

Every filter runs the same CBERS-2 model on the shipped one-orbit record. The EKFs are
checked to agree numerically before anything is timed. Figures are medians of
repeated whole-record runs; ratios are against FilterPy measured in the same run, so
they carry over between machines better than the absolute times do. Nothing here is
part of the test suite (timing assertions in tests are flaky); the script prints the
targets of issue 5 with the measured value and whether it is met. The compiled step
against a hand-written floor, and the UKF against the EKF (issue 24, items 3 and 4):
``benchmarks/bench_floor.py``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from ehf import data
from ehf.models import catalog, cbers2
from ehf.studies import montecarlo
from ehf.filters.extended import EKF
from ehf.runs.options import Options
from ehf.runs.pipeline import arrays, compare, run_arrays
from ehf.models.cbers2.tuning import default_tuning
from ehf.models.cbers2.simulate import simulate

X0 = np.array([0.0, 0.0, 0.0, 5.76, 4.64, 2.68])


def filterpy_ekf(model, a, P0, Q, R, x0=X0):
    """FilterPy's ExtendedKalmanFilter in the paper's one-step predictor form, on any model
    (its f, F, h and H: for a declared model the generated ones).

    FilterPy's ``predict`` is linear, so the nonlinear propagation is written here, as its
    users do: after FilterPy's ``update`` (Joseph form), ``x_{k+1} = f(x_k) + F_k K_k y_k``.
    """
    from filterpy.kalman import ExtendedKalmanFilter

    n, m = len(x0), a.y.shape[1]
    kf = ExtendedKalmanFilter(dim_x=n, dim_z=m)
    kf.x, kf.P, kf.Q = np.array(x0, dtype=float), P0.copy(), Q
    out = np.empty((len(a.t), n))
    for k in range(len(a.t)):
        y, u, s, dt = a.y[k], a.u[k], a.s[k], a.dt[k]
        rows = ~np.isnan(y)
        x_prior = kf.x.copy()
        F = model.F(x_prior, u, dt)
        kf.update(y[rows], lambda x, s: model.H(x, s)[rows], lambda x, s: model.h(x, s)[rows],
                  R=R[np.ix_(rows, rows)], args=(s,), hx_args=(s,))
        out[k] = kf.x
        kf.x = model.f(x_prior, u, dt) + F @ (kf.x - x_prior)
        kf.P = F @ kf.P @ F.T + kf.Q
    return out


def numpy_ekf(model, a, P0, Q, R):
    """A straightforward numpy EKF, predictor form: what one writes without a library."""
    x, P = X0.copy(), P0.copy()
    out = np.empty((len(a.t), 6))
    for k in range(len(a.t)):
        y, u, s, dt = a.y[k], a.u[k], a.s[k], a.dt[k]
        rows = ~np.isnan(y)
        H = model.H(x, s)[rows]
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R[np.ix_(rows, rows)])
        resid = y[rows] - model.h(x, s)[rows]
        out[k] = x + K @ resid
        F = model.F(x, u, dt)
        x = model.f(x, u, dt) + F @ K @ resid
        P = F @ (np.eye(6) - K @ H) @ P @ F.T + Q
    return out


def timed(fn, repeats):
    """Median wall time of ``repeats`` calls, and the last result."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def interleaved(runs, repeats):
    """Time every run once per round, ``repeats`` rounds: a machine whose speed drifts
    (a shared VM) then slows all of them alike. Returns label -> list of seconds."""
    times = {label: [] for label in runs}
    for _ in range(repeats):
        for label, fn in runs.items():
            start = time.perf_counter()
            fn()
            times[label].append(time.perf_counter() - start)
    return times


def _probe(duration):
    """In this (fresh) process: time one SOEHF run on a simulated record and measure how
    much the peak resident memory grows during the run, against the size of its outputs."""
    long = arrays(simulate(duration=duration))
    si = Options(S_bar="si")
    run_arrays(arrays(simulate(duration=60.0)), "soehf", si, engine="numba")  # load code
    import gc
    gc.collect()
    before = _status_mb("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:      # Linux: reset the peak (VmHWM) to now
        f.write("5")
    start = time.perf_counter()
    res = run_arrays(long, "soehf", si, engine="numba")
    seconds = time.perf_counter() - start
    grown = _status_mb("VmHWM") - before
    outputs = sum(getattr(res, f).nbytes for f in ("x", "P_diag", "eq15_min_eig", "gamma_max",
                                                      "gamma_used", "feasible", "innovation")) / 2**20
    print(len(long.t), seconds / len(long.t) * 1e6, grown, outputs)


def _status_mb(field):
    """A memory figure of this process from /proc/self/status, in MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/self/status")


def _probe_in_fresh_process(duration):
    import subprocess
    import sys
    out = subprocess.run([sys.executable, __file__, "--probe", str(duration)], check=True,
                         capture_output=True, text=True).stdout.split()
    return int(out[0]), float(out[1]), float(out[2]), float(out[3])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats; skip the 24-hour record")
    parser.add_argument("--probe", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.probe:
        return _probe(args.probe)
    repeats = 2 if args.quick else 5

    record = data.load(data.shipped("default"))
    a = arrays(record)
    N = len(a.t)
    model = cbers2.model()
    P0, Q, R = default_tuning(0.5)
    for name in ("ekf", "ehf", "soehf"):          # compile (or load the cache) before timing
        run_arrays(a, name, engine="numba")

    # 1. The EKFs agree before anything is timed.
    ref = EKF(model, X0, P0, Q, R).run(a.y, list(zip(a.u, a.dt)), [(s,) for s in a.s]).x
    candidates = {"FilterPy EKF": filterpy_ekf(model, a, P0, Q, R),
                  "numpy EKF": numpy_ekf(model, a, P0, Q, R),
                  "ehf EKF (numba)": run_arrays(a, "ekf", engine="numba").x}
    print(f"record: {N} steps ({a.t[-1] - a.t[0]:.0f} s at 2 Hz); machine: {platform.machine()}, "
          f"{platform.processor() or 'cpu'}, python {platform.python_version()}")
    for label, x in candidates.items():
        gap = np.abs(x - ref).max()
        print(f"  {label:18s} max |x - ehf EKF (numpy)| = {gap:.1e}")
        assert gap < 1e-8, f"{label} disagrees with the reference EKF by {gap}"

    # 2. Per step and per record.
    runs = {
        "FilterPy EKF": lambda: filterpy_ekf(model, a, P0, Q, R),
        "numpy EKF": lambda: numpy_ekf(model, a, P0, Q, R),
        "ehf EKF (numpy)": lambda: run_arrays(a, "ekf", engine="numpy"),
        "ehf EHF (numpy)": lambda: run_arrays(a, "ehf", engine="numpy"),
        "ehf SOEHF (numpy)": lambda: run_arrays(a, "soehf", engine="numpy"),
        "ehf EKF (numba)": lambda: run_arrays(a, "ekf", engine="numba"),
        "ehf EHF (numba)": lambda: run_arrays(a, "ehf", engine="numba"),
        "ehf SOEHF (numba)": lambda: run_arrays(a, "soehf", engine="numba"),
    }
    times = interleaved(runs, repeats)
    seconds = {label: statistics.median(t) for label, t in times.items()}
    base = seconds["FilterPy EKF"]
    print(f"\nmedian (and fastest) of {repeats} interleaved whole-record runs")
    print("| filter | µs per step | s per record | FilterPy / this (median) | fastest µs per step |")
    print("|---|---:|---:|---:|---:|")
    for label, s in seconds.items():
        print(f"| {label} | {s / N * 1e6:.1f} | {s:.3f} | {base / s:.1f} | {min(times[label]) / N * 1e6:.1f} |")

    # 3. The targets.
    three_filters = lambda: [run_arrays(a, f, engine="numba") for f in ("ekf", "ehf", "soehf")]
    three_seq, _ = timed(three_filters, repeats * 2)
    three, _ = timed(lambda: compare(record, engine="numba"), repeats * 2)
    mc_runs = 20 if args.quick else 100
    mc, _ = timed(lambda: montecarlo.monte_carlo(mc_runs, engine="numba"), 1)
    targets = [
        ("SOEHF per step no slower than FilterPy's EKF (ratio >= 1)",
         base / seconds["ehf SOEHF (numba)"], lambda v: v >= 1.0, "{:.1f}x"),
        ("ehf EKF at least 5x faster than FilterPy's",
         base / seconds["ehf EKF (numba)"], lambda v: v >= 5.0, "{:.1f}x"),
        ("issue 12: ehf EKF at least 50x faster per step than FilterPy's",
         base / seconds["ehf EKF (numba)"], lambda v: v >= 50.0, "{:.1f}x"),
        ("issue 12: SOEHF at least 25x faster per step than FilterPy's EKF",
         base / seconds["ehf SOEHF (numba)"], lambda v: v >= 25.0, "{:.1f}x"),
        ("EKF + EHF + SOEHF on the one-orbit record, one after another <= 0.3 s",
         three_seq, lambda v: v <= 0.3, "{:.3f} s"),
        ("the same through pipeline.compare (concurrent; with validation and metrics) <= 0.3 s",
         three, lambda v: v <= 0.3, "{:.3f} s"),
        (f"Monte Carlo {mc_runs} records x 3 filters <= {30 * mc_runs / 100:.0f} s",
         mc, lambda v: v <= 30 * mc_runs / 100, "{:.1f} s"),
    ]

    # 4. Linear cost and bounded memory: 1, 4 and (unless --quick) 24 hours of 2 Hz data.
    lengths = [6030.0, 4 * 6030.0] + ([] if args.quick else [86400.0])
    print("\n| record | steps | µs per step (SOEHF, numba) | peak memory of the run [MB] | its outputs [MB] |")
    print("|---|---:|---:|---:|---:|")
    per_step = []
    for duration in lengths:
        # Fastest of three fresh-process probes: single runs on a shared VM vary by ~40 %.
        probes = [_probe_in_fresh_process(duration) for _ in range(3)]
        steps, us, grown, outputs = min(probes, key=lambda p: p[1])
        grown = max(p[2] for p in probes)
        per_step.append(us)
        print(f"| {duration / 3600:.1f} h | {steps} | {us:.1f} | {grown:.0f} | {outputs:.0f} |")
    targets.append(("cost linear in record length (fastest µs/step, spread across lengths <= 25 %)",
                    max(per_step) / min(per_step) - 1, lambda v: v <= 0.25, "{:.0%}"))
    if not args.quick:
        targets.append(("24-hour record: run's peak memory growth (largest of 3) <= 2x its outputs",
                        grown / outputs, lambda v: v <= 2.0, "{:.2f}x"))

    # 5. The second model: a declared one (smallsat), FilterPy given its generated functions.
    ss_model = catalog.get("smallsat")
    ss_record = data.load(data.shipped("default", "smallsat"), model=ss_model)
    ss = arrays(ss_record, model=ss_model)
    ss_opts = Options(model_name="smallsat")
    x0 = np.array(ss_opts.initial_state(ss_record).x)
    P0s, Qs, Rs = ss_model.default_tuning(ss.dt_nominal)
    mine = run_arrays(ss, "ekf", ss_opts, engine="numba")          # compiles on first use
    gap = np.abs(filterpy_ekf(ss_model, ss, P0s, Qs, Rs, x0) - mine.x).max()
    print(f"\nsmallsat: {len(ss.t)} steps, {ss_model.n} states, {ss_model.m} measurements; "
          f"max |FilterPy EKF - ehf EKF (numba)| = {gap:.1e}")
    assert gap < 1e-8, f"FilterPy's EKF disagrees with ehf's on smallsat by {gap}"
    ss_times = interleaved({
        "FilterPy EKF": lambda: filterpy_ekf(ss_model, ss, P0s, Qs, Rs, x0),
        "ehf EKF (numba)": lambda: run_arrays(ss, "ekf", ss_opts, engine="numba"),
        "ehf SOEHF (numba)": lambda: run_arrays(ss, "soehf", ss_opts.replace(gamma=1e-4),
                                                engine="numba")}, repeats)
    ss_sec = {label: statistics.median(t) for label, t in ss_times.items()}
    print("| smallsat filter | µs per step | FilterPy / this (median) |\n|---|---:|---:|")
    for label, sec in ss_sec.items():
        print(f"| {label} | {sec / len(ss.t) * 1e6:.1f} | {ss_sec['FilterPy EKF'] / sec:.1f} |")
    targets.append(("issue 20: on smallsat, ehf EKF at least 20x FilterPy's EKF (same generated "
                    "Jacobians)", ss_sec["FilterPy EKF"] / ss_sec["ehf EKF (numba)"],
                    lambda v: v >= 20.0, "{:.1f}x"))

    print("\n| target | measured | met |\n|---|---:|:---:|")
    for text, value, ok, fmt in targets:
        print(f"| {text} | {fmt.format(value)} | {'yes' if ok(value) else 'no'} |")


if __name__ == "__main__":
    main()
