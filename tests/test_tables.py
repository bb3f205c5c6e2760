"""ehf.data.tables.write_csv writes the bytes pandas' to_csv writes, for every frame."""

import io

import numpy as np
import pandas as pd
import pytest

from ehf.data import tables


def pandas_bytes(frame, float_format):
    text = io.StringIO()
    frame.to_csv(text, index=False, float_format=float_format)
    return text.getvalue().encode("utf-8")


def ours(frame, float_format):
    fh = io.BytesIO()
    tables.write_csv(frame, fh, float_format)
    return fh.getvalue()


def awkward_floats(rng, n):
    """Floats over 600 decades, with the values where formatting goes wrong: NaN, both
    infinities, both zeros, ties of the 10th digit, powers of ten, subnormals."""
    x = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    special = [np.nan, np.inf, -np.inf, 0.0, -0.0, 0.5, 1e10, 9999999999.5, 12345678905.0,
               1e-5, 1e-4, 0.0001234567895, 5e-324, 1.7976931348623157e308, 123456789.05]
    x[:len(special)] = special
    return x


@pytest.mark.parametrize("float_format", ["%.10g", "%.6g", "%.17g", "%.3f"])
def test_the_bytes_are_pandas_bytes_for_floats_bools_ints_and_strings(float_format,
                                                                      monkeypatch):
    monkeypatch.setattr(tables, "BLOCK", 4096)
    rng = np.random.default_rng(3)
    n = 2 * tables.BLOCK + 17                 # several blocks, the last one short
    frame = pd.DataFrame({
        "t": [f"{0.5 * k:.10g}" for k in range(n)],
        "filter": rng.choice(["ekf", "a,b", 'say "x"', "line\nbreak"], n),
        "x": awkward_floats(rng, n),
        "y": rng.standard_normal(n),
        "k": rng.integers(-5, 5, n),
        "ok": rng.random(n) > 0.5,
    })
    frame.loc[rng.choice(n, 50), "y"] = np.nan
    assert ours(frame, float_format) == pandas_bytes(frame, float_format)


def test_a_frame_without_missing_values_and_an_empty_one():
    frame = pd.DataFrame({"a": [1.0, 2.5], "b": [True, False]})
    assert ours(frame, "%.10g") == pandas_bytes(frame, "%.10g") == b"a,b\n1,True\n2.5,False\n"
    empty = frame.iloc[:0]
    assert ours(empty, "%.10g") == pandas_bytes(empty, "%.10g")


@pytest.mark.parametrize("column", [
    pd.array([1, None, 3], dtype="Int64"),                     # nullable integers
    [1.0, "text", None],                                       # mixed objects
    np.array([1.5, 2.5, 3.5], dtype=np.float32),
    pd.to_datetime(["2026-01-01", "2026-01-02", "2026-01-03"]),
])
def test_other_columns_are_written_by_pandas_itself(column):
    frame = pd.DataFrame({"a": [1.0, np.nan, 3.0], "b": column})
    assert tables._columns(frame, "%.10g") is None
    assert ours(frame, "%.10g") == pandas_bytes(frame, "%.10g")


def test_compare_estimates_are_written_as_pandas_writes_them():
    from ehf import data
    from ehf.runs import pipeline

    record = data.load(data.shipped("default")).iloc[:600]
    estimates, metrics, _ = pipeline.compare(record, ("ekf", "soehf"), engine="numpy")
    frame = data.format_frame_for_csv(estimates)
    assert ours(frame, data.FLOAT_FORMAT) == pandas_bytes(frame, data.FLOAT_FORMAT)
    assert ours(metrics, "%.6g") == pandas_bytes(metrics, "%.6g")
