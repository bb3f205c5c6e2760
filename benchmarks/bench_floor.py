"""Benchmark: ehf's compiled step against a fair floor, in one run (issue 24, item 3).

    python benchmarks/bench_floor.py             # 7 interleaved rounds, both shipped models
    python benchmarks/bench_floor.py --rounds 3  # quicker

The floor is the EKF one would write by hand for one model and nothing else: a fixed-size,
allocation-free numba loop (buffers made once per record) over the model's own generated
``f, F, h, H`` (``model.generated``, with ``model.p``), which skips missing rows and
applies ehf's innovation gate (a row is dropped where its residual exceeds ``gate``
predicted standard deviations ``sqrt((H P H^T + R)_ii)``), in the one-step predictor form
of ehf's EKF::

    S = H P H^T + R (rows in use),  K = P H^T S^-1      (by a Cholesky factor of S)
    x_post = x + K y~,   x_next = f(x) + F K y~,   P_next = F (P - K H P) F^T + q_scale Q

It writes the filtered estimate and the diagonal of ``P - K H P`` at every step, as ehf's
engine writes them (with the rest of its outputs). What it leaves out is what ehf's step
does besides the arithmetic above: its checks (P positive definite, every result finite),
its other outputs, sub-steps across gaps and the gate's lock-out recovery (the shipped
records have neither a gap nor a lock-out, which the script checks).

Before anything is timed the floor is checked equal to ehf's compiled EKF
(:func:`ehf.runs.pipeline.run_arrays`, ``engine="numba"``) on each shipped record. Then the
floor and ehf's compiled EKF, SOEHF and UKF (each as ``run_arrays`` calls its engine,
:func:`ehf.runs.pipeline.runner`, with the default options: the SOEHF at the paper's
gamma, the guard acting) are timed in interleaved rounds, each round keeping the fastest
of a few whole-record runs of each, and the medians (with their range over the rounds) of
the per-step times and of each round's ratios are printed with the machine and the
targets of issue 24 (EKF within 1.5x of the floor, SOEHF within 3x, UKF at most 4x the
EKF). Ratios measured in one run carry over between machines better than the times do.
Nothing here is part of the test suite.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import numba

from ehf import data
from ehf.models import catalog, cbers2
from ehf.runs.options import Options
from ehf.runs.pipeline import arrays, run_arrays, runner

#: The targets of issue 24 (item 3; item 4 for the UKF), as ratios of per-step times.
EKF_TARGET, SOEHF_TARGET, UKF_TARGET = 1.5, 3.0, 4.0


def floor_loop(model):
    """The floor compiled for ``model``: ``loop(p, Y, U, S, DT, QS, Q, R, gate, x, P,
    X_out, Pd_out)`` runs a record, advancing ``x, P`` in place."""
    g = model.generated
    jit = dict(nogil=True, _nrt=False)      # as ehf compiles them: they only fill buffers
    f, F, h, H = (numba.njit(**jit)(fn) for fn in (g.f, g.F, g.h, g.H))
    n, m = model.n, model.m

    @numba.njit(**jit)
    def run(p, Y, U, S, DT, QS, Q, R, gate, x, P, X_out, Pd_out, fx, Fm, hx, Hm, T, Sm, rows,
            yr, Ky, PM, FP):
        gate2 = gate * gate
        for k in range(Y.shape[0]):
            y, u, s, dt = Y[k], U[k], S[k], DT[k]
            f(x, u, dt, p, fx)
            F(x, u, dt, p, Fm)
            h(x, s, p, hx)
            H(x, s, p, Hm)
            q = 0                                   # rows present and passed by the gate
            for r in range(m):
                if np.isnan(y[r]):
                    continue
                res = y[r] - hx[r]
                spread = R[r, r]
                for j in range(n):                  # T[q] = H[r] P, spread = H[r] P H[r]^T + R_rr
                    v = 0.0
                    for i in range(n):
                        v += Hm[r, i] * P[i, j]
                    T[q, j] = v
                    spread += v * Hm[r, j]
                if res * res > gate2 * spread:
                    continue
                rows[q] = r
                yr[q] = res
                q += 1
            for a in range(q):                      # S = H P H^T + R, its Cholesky factor
                for b in range(a + 1):
                    v = R[rows[a], rows[b]]
                    for j in range(n):
                        v += T[a, j] * Hm[rows[b], j]
                    for c in range(b):
                        v -= Sm[a, c] * Sm[b, c]
                    if a == b:
                        Sm[a, a] = np.sqrt(v)
                    else:
                        Sm[a, b] = v / Sm[b, b]
            for a in range(q):                      # V = L^-1 (H P), z = L^-1 y~ (in place)
                d = 1.0 / Sm[a, a]
                v = yr[a]
                for c in range(a):
                    v -= Sm[a, c] * yr[c]
                yr[a] = v * d
                for j in range(n):
                    v = T[a, j]
                    for c in range(a):
                        v -= Sm[a, c] * T[c, j]
                    T[a, j] = v * d
            for i in range(n):                      # K y~ = V^T z, P - K H P = P - V^T V
                v = 0.0
                for a in range(q):
                    v += T[a, i] * yr[a]
                Ky[i] = v
                X_out[k, i] = x[i] + v
                for j in range(i, n):
                    w = P[i, j]
                    for a in range(q):
                        w -= T[a, i] * T[a, j]
                    PM[i, j] = w
                    PM[j, i] = w
                Pd_out[k, i] = PM[i, i]
            for i in range(n):                      # x_next = f + F K y~
                v = fx[i]
                for j in range(n):
                    v += Fm[i, j] * Ky[j]
                x[i] = v
            for i in range(n):                      # P_next = F PM F^T + q_scale Q
                for j in range(n):
                    v = 0.0
                    for c in range(n):
                        v += Fm[i, c] * PM[c, j]
                    FP[i, j] = v
            qs = QS[k]
            for i in range(n):
                for j in range(i, n):
                    v = qs * Q[i, j]
                    for c in range(n):
                        v += FP[i, c] * Fm[j, c]
                    P[i, j] = v
                    P[j, i] = v

    def loop(p, Y, U, S, DT, QS, Q, R, gate, x, P, X_out, Pd_out):
        # the buffers of a record (the matrices zeroed once: the generated functions write
        # only their structurally non-zero entries)
        run(p, Y, U, S, DT, QS, Q, R, gate, x, P, X_out, Pd_out, np.empty(n),
            np.zeros((n, n)), np.empty(m), np.zeros((m, n)), np.empty((m, n)),
            np.zeros((m, m)), np.empty(m, np.int64), np.empty(m), np.empty(n),
            np.empty((n, n)), np.empty((n, n)))

    return loop


class Case:
    """A shipped record of a model, with what the floor and ehf's filters run on it."""

    def __init__(self, label, model, options, record):
        self.label, self.model, self.options = label, model, options
        self.a = a = arrays(record, model=model)
        self.N = len(a.t)
        ekf = options.parameters("ekf", dt=a.dt_nominal)
        self.state = options.initial_state(record)
        self.Q, self.R, self.gate = ekf.Q.copy(), ekf.R.copy(), float(ekf.gate)
        self.floor = floor_loop(model)
        for name, value in (("substeps", a.substeps), ("gap_q", a.gap_q)):
            if name == "substeps" and np.any(value != 1) or name == "gap_q" and np.any(value):
                raise SystemExit(f"{label}: the record has a bridged gap ({name}), which the "
                                 "floor does not bridge")

    def run_floor(self):
        a, m = self.a, self.model
        x, P = np.array(self.state.x, dtype=float), np.array(self.state.P, dtype=float)
        X, Pd = np.empty((self.N, m.n)), np.empty((self.N, m.n))
        self.floor(m.p, a.y, np.ascontiguousarray(a.u, dtype=float),
                   np.ascontiguousarray(a.s, dtype=float), a.dt, a.q_scale, self.Q, self.R,
                   self.gate, x, P, X, Pd)
        return X, Pd

    def run(self, name):
        return run_arrays(self.a, name, self.options, engine="numba")

    def engine(self, name):
        """The engine's call for ``name`` with every argument bound, as run_arrays makes it
        (options, parameters and state built once, outside the timing)."""
        return runner(self.a, name, self.options, "numba")


def cases():
    out = [Case("cbers2", cbers2.model(), Options(), data.load(data.shipped("default")))]
    ss = catalog.get("smallsat")
    out.append(Case("smallsat", ss, Options(model_name="smallsat"),
                    data.load(data.shipped("default", "smallsat"), model=ss)))
    return out


def check(case):
    """The floor equals ehf's compiled EKF on the record (before anything is timed)."""
    X, Pd = case.run_floor()
    ref = case.run("ekf")
    if ref.widened.any():
        raise SystemExit(f"{case.label}: ehf's EKF widened P (a lock-out), which the floor "
                         "does not do")
    dx = np.abs(X - ref.x).max() / np.abs(ref.x).max()
    dp = np.abs(Pd - ref.P_diag).max() / np.abs(ref.P_diag).max()
    print(f"  {case.label}: {case.N} steps, {case.model.n} states, {case.model.m} measurements; "
          f"floor - ehf EKF: max |dx| / max |x| = {dx:.1e}, max |dP_diag| / max P_diag = "
          f"{dp:.1e}; rows rejected by the gate {int(ref.rejected.sum())}")
    assert dx < 1e-10 and dp < 1e-10, (case.label, dx, dp)


def machine():
    cpu = platform.processor() or "cpu"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = ", load %.2f %.2f %.2f" % os.getloadavg() if hasattr(os, "getloadavg") else ""
    return (f"{platform.system()} {platform.machine()}, {cpu}, {os.cpu_count()} cores{load}; "
            f"python {platform.python_version()}, numpy {np.__version__}, "
            f"numba {numba.__version__}")


FILTERS = ("EKF", "SOEHF", "UKF")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds (default 7)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="whole-record runs per filter per round, fastest kept (default 3)")
    args = parser.parse_args()

    print(f"machine: {machine()}")
    all_cases = cases()
    for case in all_cases:          # compile (or load the cache) and check before timing
        for name in FILTERS:
            case.run(name.lower())
        check(case)

    for case in all_cases:
        runs = {"floor": case.run_floor}
        runs.update({name: case.engine(name.lower()) for name in FILTERS})
        times = {label: [] for label in runs}
        for _ in range(args.rounds):
            for label, fn in runs.items():
                best = np.inf
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    fn()
                    best = min(best, time.perf_counter() - start)
                times[label].append(best / case.N * 1e6)
        med = {label: statistics.median(t) for label, t in times.items()}
        print(f"\n{case.label}: us per step, median of {args.rounds} interleaved rounds "
              f"(each the fastest of {args.repeats} whole-record runs) [range over rounds]")
        for label, t in times.items():
            print(f"  {label:6s} {med[label]:6.3f}  [{min(t):.3f} - {max(t):.3f}]")
        print("  ratio: median of the rounds' ratios [range]; target; met")
        for a, b, target in (("EKF", "floor", EKF_TARGET), ("SOEHF", "floor", SOEHF_TARGET),
                             ("UKF", "EKF", UKF_TARGET)):
            r = [ta / tb for ta, tb in zip(times[a], times[b])]
            value = statistics.median(r)
            print(f"  {a + ' / ' + b:14s} {value:5.2f}  [{min(r):.2f} - {max(r):.2f}]; "
                  f"<= {target}; {'yes' if value <= target else 'no'}")


if __name__ == "__main__":
    main()
