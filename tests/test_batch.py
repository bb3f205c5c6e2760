"""The batched kernel (ehf.studies.batch) gives the per-record compiled path's numbers, run by run.

Both run the same model and step (ehf.filters.fast._model, ehf.core.recursion.step_into) operation for
operation, and the summary sums the window's steps in the order numpy's mean does, so
the tables are compared exactly, not to a tolerance.
"""

import dataclasses
import importlib.util

import numpy as np
import pandas as pd
import pytest

from ehf.models.cbers2 import STATE
from ehf.runs.metrics import error_metrics, nominal_share
from ehf.runs.options import Options
from ehf.runs.pipeline import arrays, run_arrays
from ehf.core.recursion import FilterError
from ehf.models.cbers2.simulate import simulate

pytestmark = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                reason="numba not installed")

CASES = [("ekf", Options()), ("ehf", Options()), ("soehf", Options()),
         ("soehf", Options(S_bar="si", G="I")),
         ("ehf", Options(infeasible="raise")),              # Eq. 15 fails: stops
         ("ehf", Options(infeasible="bound")),              # bounded; diverges across the gap
         ("soehf", Options(infeasible="ekf", gamma=1e-2)),
         ("soehf", Options(gamma=1e-3, S_bar=(1, 1, 1, 0.5, 0.5, 0.5), eta=0.9))]


@pytest.fixture(scope="module")
def records():
    gapped = simulate(duration=400.0, seed=3)
    gapped = gapped[(gapped.t < 150) | (gapped.t > 170)].reset_index(drop=True)
    no_truth = dataclasses.replace(arrays(simulate(duration=200.0, seed=4)), truth=None)
    return [arrays(simulate(duration=300.0, seed=1)), arrays(simulate(duration=450.0, seed=2)),
            arrays(gapped), no_truth]


def configurations(cases, dt=0.5):
    return [(o.parameters(f, dt), o.initial_state()) for f, o in cases]


def expected_row(a, filter, options):
    """The summary of one run as the per-record path gives it (ehf.runs.pipeline.run_arrays)."""
    nan = float("nan")
    try:
        res = run_arrays(a, filter, options, engine="numba")
    except FilterError as exc:
        return dict(status=exc.cause, step=exc.step, feasible_share=nan, nominal_share=nan,
                    rejected=int(exc.partial.rejected.sum()),
                    **{f"{c}_{s}": nan for s in STATE for c in ("rmse", "mse_over_P", "mean_P")})
    row = dict(status="ok", step=-1, feasible_share=float(np.mean(res.feasible)),
               nominal_share=nominal_share(res.gamma_used, options.nominal_gamma(filter)),
               rejected=int(res.rejected.sum()))
    truth = np.full_like(res.x, np.nan) if a.truth is None else a.truth   # mean P needs none
    m = error_metrics(a.t, res.x, res.P_diag, truth).set_index("state")
    return dict(row, **{f"{c}_{s}": m.loc[s, c] for s in STATE
                        for c in ("rmse", "mse_over_P", "mean_P")})


def expected_table(records, cases, jobs):
    from ehf.studies.batch import COLUMNS
    rows = [dict(record=r, configuration=c, **expected_row(records[r], *cases[c]))
            for r, c in jobs]
    return pd.DataFrame(rows, columns=list(COLUMNS))


@pytest.fixture(scope="module")
def table(records):
    from ehf.studies import batch
    return batch.run_batch(Options().model(), records, configurations(CASES), workers=2)


def test_every_number_equals_the_per_record_path_run_by_run(records, table):
    assert {a.dt_nominal for a in records} == {0.5} and records[2].substeps.max() > 1
    jobs = [(r, c) for r in range(len(records)) for c in range(len(CASES))]
    pd.testing.assert_frame_equal(table, expected_table(records, CASES, jobs), check_exact=True)
    # The cases reach what they are there for: every status, bounded and rejected steps.
    assert set(table.status) == {"ok", "eq15_failed", "diverged"}
    bound = table[table.configuration == 5]
    assert (bound.nominal_share < 1).any() and (bound.rejected > 0).any()
    assert table.query("record == 3").rmse_phi.isna().all()
    assert table.query("record == 3 and status == 'ok'").mean_P_phi.notna().all()
    assert table.query("record != 3 and status == 'ok'").rmse_phi.notna().all()


def test_one_or_two_threads_give_the_same_table(records, table):
    from ehf.studies import batch
    assert len(table) > 2 * batch.CHUNK_JOBS                  # the threads share chunks
    one = batch.run_batch(Options().model(), records, configurations(CASES), workers=1)
    pd.testing.assert_frame_equal(one, table, check_exact=True)


def test_explicit_jobs_in_their_order_and_a_window(records, table):
    from ehf.studies import batch
    jobs = [(1, 2), (0, 0), (1, 2), (2, 4)]
    some = batch.run_batch(Options().model(), records, configurations(CASES), jobs=jobs)
    expected = table.set_index(["record", "configuration"]).loc[jobs].reset_index()
    pd.testing.assert_frame_equal(some, expected, check_exact=True)
    # Another window: every step scored, as error_metrics scores its window.
    whole = batch.run_batch(Options().model(), records[:1], configurations(CASES[:1]),
                            window=lambda t: np.ones(len(t), dtype=bool))
    a = records[0]
    res = run_arrays(a, "ekf", Options(), engine="numba")
    err = res.x - a.truth
    np.testing.assert_array_equal(whole[[f"rmse_{s}" for s in STATE]].to_numpy()[0],
                                  np.sqrt(np.mean(err**2, axis=0)))
    assert not np.array_equal(whole.rmse_phi, table.rmse_phi[:1])


def test_the_printed_equations_model(records):
    from ehf.studies import batch
    o = Options(kinematics="printed", dss="printed")
    cases = [("ekf", o), ("soehf", o.replace(gamma=1e-3))]
    got = batch.run_batch(o.model(), records[:2], configurations(cases))
    pd.testing.assert_frame_equal(got, expected_table(records[:2], cases, [(r, c) for r in (0, 1)
                                                                           for c in (0, 1)]),
                                  check_exact=True)


def test_no_jobs_gives_an_empty_table(records):
    from ehf.studies import batch
    got = batch.run_batch(Options().model(), records, configurations(CASES), jobs=[])
    assert got.empty and list(got.columns) == list(batch.COLUMNS)


@pytest.mark.parametrize("change, message", [
    (dict(jobs=[(4, 0)]), "names record 4, which does not exist"),
    (dict(jobs=[(0, -1)]), "names configuration -1, which does not exist"),
    (dict(jobs=[(0, 0, 0)]), r"pairs of integers, shape \(J, 2\)"),
    (dict(jobs=[(0.0, 1.0)]), "pairs of integers"),
    (dict(workers=0), "workers must be an integer >= 1"),
    (dict(workers=1.5), "workers must be an integer >= 1"),
    (dict(model="pendulum"), "CBERS-2 model only"),
    (dict(configurations="R 3x3"), "configuration 0 does not match the CBERS-2 model: the "
                                   "model has 6 states and 4 measurements"),
    (dict(configurations="x0 of 2"), "configuration 0 does not match.*x0 has 2 states"),
    (dict(configurations="no state"), r"configuration 0 must be a pair \(ehf.core.recursion.Param"),
    (dict(records="frame"), "record 0 must be ehf.runs.pipeline.Arrays"),
    (dict(records="short u"), r"record 0: u must have shape \(601, 3\)"),
    (dict(window=lambda t: t[1:] > 0), r"window\(t\) must be a mask of shape"),
])
def test_bad_input_is_a_value_error(records, change, message):
    from ehf.studies import batch
    from ehf.models.examples import Pendulum
    from ehf.core.recursion import Parameters, State
    a = records[0]
    o = Options()
    kw = dict(model=o.model(), records=records[:1], configurations=configurations(CASES[:1]))
    special = {
        "pendulum": Pendulum(),
        "R 3x3": [(Parameters(Q=np.eye(6), R=np.eye(3)), o.initial_state())],
        "x0 of 2": [(o.parameters("ekf", 0.5), State.initial([0.0, 0.0], np.eye(2)))],
        "no state": [o.parameters("ekf", 0.5)],
        "frame": [simulate(duration=10.0)],
        "short u": [dataclasses.replace(a, u=a.u[:-1])],
    }
    for name, value in change.items():
        kw[name] = special.get(value, value) if isinstance(value, str) else value
    with pytest.raises(ValueError, match=message):
        batch.run_batch(**kw)


@pytest.mark.slow
def test_the_shipped_records_whole():
    """The long records: a whole orbit each, where the bound policy's P grows far (and any
    difference in the order of operations would show)."""
    from ehf import data
    from ehf.studies import batch
    shipped = [arrays(data.load(data.shipped(name))) for name in ("default", "stress")]
    dt = shipped[0].dt_nominal
    got = batch.run_batch(Options().model(), shipped, configurations(CASES, dt), workers=2)
    jobs = [(r, c) for r in range(len(shipped)) for c in range(len(CASES))]
    pd.testing.assert_frame_equal(got, expected_table(shipped, CASES, jobs), check_exact=True)
