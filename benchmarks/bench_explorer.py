"""Benchmark: one slider move of the explorer, against FilterPy's EKF, in one run.

    pip install -r benchmarks/requirements.txt     # FilterPy, for benchmarking only
    python benchmarks/bench_explorer.py            # about half a minute

On the shipped one-orbit record, with the explorer's default choice (EKF, EHF and SOEHF),
it times, interleaved round by round so that a drifting machine slows all alike:

* the filters' re-run (``ehf.runs.pipeline.compare`` with the three filters, as an update does);
* drawing and encoding the figure (``Explorer._draw``: six panels and the atlas, PNG);
* a whole slider update (setting ``explorer.gamma.value``), readout included;
* FilterPy's ``ExtendedKalmanFilter`` over the same record (``bench_filters.filterpy_ekf``).

and prints the two targets of issue 13 as measured ratios: drawing plus encoding no slower
than the filters' re-run, and a whole update at most 0.5x FilterPy's EKF. Medians of
``--repeats`` rounds; the machine is printed with them.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_filters import X0, filterpy_ekf, interleaved  # noqa: E402

from ehf.models import cbers2  # noqa: E402
from ehf.runs import pipeline
from ehf.apps.explorer import FILTER_CHOICES, Explorer  # noqa: E402
from ehf.models.cbers2.tuning import default_tuning  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    explorer = Explorer(engine="numba")
    record = explorer.records[explorer.record.value]
    filters = FILTER_CHOICES[explorer.filters.value]
    a = pipeline.arrays(record)
    model = cbers2.model()
    P0, Q, R = default_tuning(0.5)
    gammas = iter([1e-3, 3e-4] * (args.repeats + 1))
    assert abs(filterpy_ekf(model, a, P0, Q, R)[0] - X0).max() < 1.0   # it runs, near x0

    runs = {
        "filters' re-run": lambda: pipeline.compare(record, filters, explorer.options(),
                                                     engine="numba"),
        "drawing + PNG": lambda: explorer._draw(record, filters),
        "whole slider update": lambda: setattr(explorer.gamma, "value", next(gammas)),
        "FilterPy EKF": lambda: filterpy_ekf(model, a, P0, Q, R),
    }
    times = interleaved(runs, args.repeats)
    s = {label: statistics.median(t) for label, t in times.items()}

    print(f"record: {len(a.t)} steps; filters: {', '.join(filters)}; machine: "
          f"{platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"medians of {args.repeats} interleaved rounds")
    for label, seconds in s.items():
        print(f"  {label:22s} {seconds:7.3f} s")
    draw = s["drawing + PNG"] / s["filters' re-run"]
    update = s["whole slider update"] / s["FilterPy EKF"]
    print(f"target: drawing + PNG <= filters' re-run: {draw:.2f}x ({'met' if draw <= 1 else 'missed'})")
    print(f"target: whole update <= 0.5x FilterPy's EKF: {update:.2f}x "
          f"({'met' if update <= 0.5 else 'missed'})")


if __name__ == "__main__":
    main()
