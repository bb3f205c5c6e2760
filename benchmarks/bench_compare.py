"""Benchmark: where the main job's time goes, phase by phase, against the filters' own.

    python benchmarks/bench_compare.py                 # 1-hour and 24-hour records
    python benchmarks/bench_compare.py --hours 1 24 72 # and a 72-hour one (peak memory)

Each case simulates a record of that length (default scenario, seed 7, 2 Hz), then runs
``python -m ehf compare`` on it in a fresh process, warm (the compiled filters are
compiled first, by an untimed run), and times every phase of that process: reading and
validating the record, the filters, scoring, the CSV files, the figures and ``run.json``.
The filters' own time is measured in the same process after the run, each filter once
on one thread; the ratio the issue asks about is (everything ``compare`` does besides
the filters) / (the filters' own time). Peak memory is the process' maximum resident set.
Ratios come from one process and carry between machines better than the seconds do;
nothing here is a test (timing assertions are flaky).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PHASES = (  # (label, module, attribute): the functions timed, in the order they run
    ("read + validate", "ehf.data", "load"),
    ("validate (every call)", "ehf.data", "validate"),
    ("arrays", "ehf.runs.pipeline", "arrays"),
    ("filters (threads)", "ehf.runs.pipeline", "wait"),
    ("CSV", "ehf.apps.outputs", "write_csv"),
    ("figures", "ehf.apps.plots", "save_all"),
    ("run.json", "ehf.apps.outputs.OutputDir", "describe"),
)


def _child(record, out):
    """Run ``compare`` in this process with every phase of :data:`PHASES` timed."""
    import importlib
    import resource

    spent = {label: 0.0 for label, _, _ in PHASES}

    def timed(label, fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[label] += time.perf_counter() - t
        return wrapper

    for label, module, name in PHASES:
        owner = module.rsplit(".", 1)
        try:
            target = importlib.import_module(module)
        except ModuleNotFoundError:       # a class: module.Class
            target = getattr(importlib.import_module(owner[0]), owner[1])
        setattr(target, name, timed(label, getattr(target, name)))
    from ehf.apps import cli
    from ehf import data
    from ehf.runs import pipeline
    from ehf.filters import registry

    start = time.perf_counter()
    code = cli.main(["compare", str(record), "--out", str(out), "--quiet"])
    total = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    a = pipeline.arrays(data.load(record))
    own = 0.0
    for name in registry.PAPER:
        t = time.perf_counter()
        pipeline.run_arrays(a, name)
        own += time.perf_counter() - t
    print(json.dumps(dict(code=code, total=total, phases=spent, filters_own=own,
                          peak_mb=peak_mb, rows=len(a.t))))


def _case(hours, tmp):
    from ehf import data
    from ehf.models.cbers2.simulate import simulate

    record = Path(tmp) / f"record_{hours}h.csv"
    data.save(simulate(duration=hours * 3600.0, seed=7), record)
    env = dict(os.environ, PYTHONHASHSEED="0")
    for i in range(2):                 # the first run compiles (and is not reported)
        out = Path(tmp) / f"out_{hours}h_{i}"
        proc = subprocess.run([sys.executable, __file__, "--child", str(record), str(out)],
                              capture_output=True, text=True, env=env, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hours", type=float, nargs="+", default=[1, 24])
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child(*args.child)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, {platform.system()} {platform.release()}")
    with tempfile.TemporaryDirectory() as tmp:
        for hours in args.hours:
            r = _case(hours, tmp)
            print(f"\n{hours:g}-hour record ({r['rows']} samples): compare {r['total']:.2f} s, "
                  f"peak memory {r['peak_mb']:.0f} MB")
            for label, seconds in r["phases"].items():
                print(f"  {label:<20}{seconds:7.2f} s  {100 * seconds / r['total']:5.1f} %")
            other = r["total"] - r["phases"]["filters (threads)"]
            print(f"  the filters' own time (each once, one thread): {r['filters_own']:.2f} s")
            print(f"  everything else / the filters' own time: "
                  f"{other / r['filters_own']:.1f}x (issue 24's target: at most 4x at 24 h)")
            if hours >= 72:
                print(f"  peak memory {r['peak_mb']:.0f} MB (target: under 1 GB at 72 h)")


if __name__ == "__main__":
    sys.exit(main())
