"""The loader on faults that real telemetry produces: ms time, impossible values, gaps,
inexact timestamps, compressed/binary/non-UTF-8 files, short records (``ehf.data``)."""

import bz2
import gzip
import zipfile

import numpy as np
import pandas as pd
import pytest

from ehf import data
from ehf.models.cbers2 import simulate as sim


@pytest.fixture(scope="module")
def small():
    return data.validate(sim.simulate(duration=60.0))


@pytest.fixture(scope="module")
def default():
    return data.load(data.shipped("default"))


def write(tmp_path, df, name="rec.csv"):
    path = tmp_path / name
    df.to_csv(path, index=False)
    return path


def one_line_error(call, match):
    """Run ``call``; it must raise a one-line RecordError matching ``match``."""
    with pytest.raises(data.RecordError, match=match) as info:
        call()
    assert "\n" not in str(info.value)
    return str(info.value)


# ----------------------------------------------------------------------------- 1. time in ms

def test_time_in_milliseconds_is_rejected(tmp_path, default):
    path = write(tmp_path, default.assign(t=default["t"] * 1000.0), "ms.csv")
    msg = one_line_error(lambda: data.load(path),
                         r"ms.csv: column 't', line 2: time looks like milliseconds .*"
                         r"the schema wants seconds")
    assert "median step 500" in msg


@pytest.mark.parametrize("duration,dt", [(600.0, 1.0), (60.0, 0.1), (6030.0, 10.0)],
                         ids=["1 Hz", "10 Hz", "0.1 Hz"])
def test_genuine_records_at_other_rates_pass_the_milliseconds_rule(tmp_path, duration, dt):
    rec = sim.simulate(duration=duration, dt=dt)
    back = data.load(write(tmp_path, rec))
    assert len(back) == len(rec)


def test_milliseconds_rule_skips_a_sun_vector_that_barely_moves(small):
    # Two samples: the sun vector turns by 0.5 s x omega0 = 5e-4 rad < SUN_STILL.
    two = small.iloc[:2]
    assert len(data.validate(two.assign(t=two["t"] * 1000.0))) == 2
    # A still sun vector (e.g. filled in as a constant) is not judged either.
    still = small.assign(s0x=small["s0x"].iloc[0], s0y=small["s0y"].iloc[0],
                         s0z=small["s0z"].iloc[0])
    assert len(data.validate(still.assign(t=still["t"] * 1000.0))) == len(small)


def test_milliseconds_rule_on_a_short_record(small):
    """60 s at 2 Hz: the sun turns 3.6 deg, enough to tell ms from s."""
    with pytest.raises(data.RecordError, match="time looks like milliseconds"):
        data.validate(small.assign(t=small["t"] * 1000.0))


# ----------------------------------------------------------------------------- 2. impossible values

IMPOSSIBLE = [
    ("dss1", 250.0, "angle", "deg"), ("dss2", -181.0, "angle", "deg"),
    ("ires_roll", 999.0, "angle", "deg"), ("ires_pitch", -360.0, "angle", "deg"),
    ("phi_true", 190.0, "angle", "deg"), ("psi_true", -400.0, "angle", "deg"),
    ("gx", 12.5, "rate", "deg/s"), ("gz", -215.0, "rate", "deg/s"),
]


@pytest.mark.parametrize("col,value,what,unit", IMPOSSIBLE, ids=[c[0] for c in IMPOSSIBLE])
def test_impossible_values_raise_naming_column_line_and_value(tmp_path, small, col, value,
                                                                what, unit):
    rec = small.copy()
    rec.loc[5, col] = value
    path = write(tmp_path, rec)
    msg = one_line_error(lambda: data.load(path),
                         rf"rec.csv: column '{col}', line 7: impossible {what} "
                         rf"{value!r} {unit} \(beyond \+-")
    if col in data.GYRO:
        assert "MAX_RATE_DEG_S" in msg and f"{data.MAX_RATE_DEG_S:g} deg/s" in msg


def test_angles_at_the_limit_are_possible(small):
    rec = small.copy()
    rec.loc[3, "ires_roll"], rec.loc[4, "ires_pitch"] = 180.0, -180.0
    rec.loc[5, "gy"] = -data.MAX_RATE_DEG_S
    assert data.validate(rec).attrs["impossible"] == dict.fromkeys(data.MEASUREMENTS, 0)


def test_impossible_sensor_values_can_be_set_missing_and_counted(tmp_path, small):
    rec = small.copy()
    rec.loc[[5, 9], "ires_roll"] = [999.0, -200.0]
    rec.loc[3, "dss2"] = 400.0
    path = write(tmp_path, rec)
    back = data.load(path, impossible="missing")
    assert back.attrs["impossible"] == {"dss1": 0, "dss2": 1, "ires_roll": 2, "ires_pitch": 0}
    assert np.isnan(back.loc[[5, 9], "ires_roll"]).all() and np.isnan(back.loc[3, "dss2"])
    np.testing.assert_array_equal(back["ires_pitch"], small["ires_pitch"])
    # Same through validate, and validating again keeps the count.
    frame = data.validate(rec, source="mem", impossible="missing")
    assert frame.attrs["impossible"] == back.attrs["impossible"]
    assert data.validate(frame).attrs["impossible"] == back.attrs["impossible"]
    # The default still raises on the same file.
    with pytest.raises(data.RecordError, match="column 'dss2', line 5: impossible angle"):
        data.load(path)


@pytest.mark.parametrize("col,value", [("gy", 50.0), ("theta_true", 270.0)])
def test_impossible_gyro_and_truth_values_always_raise(small, col, value):
    rec = small.copy()
    rec.loc[2, col] = value
    one_line_error(lambda: data.validate(rec, source="mem", impossible="missing"),
                   rf"mem: column '{col}', line 4: impossible")


def test_impossible_option_is_checked(small):
    with pytest.raises(ValueError, match="impossible must be one of"):
        data.validate(small, impossible="drop")


# ----------------------------------------------------------------------------- 3. time report

def test_time_report_of_a_regular_record(default):
    rep = data.time_report(default["t"])
    assert rep.median_dt == 0.5 and rep.gaps == [] and rep.longest_gap == 0.0
    assert rep.jitter == pytest.approx(0.0, abs=1e-9)
    assert data.time_report(default) == rep            # a record frame works too


def test_time_report_finds_gaps_and_jitter_without_raising(small):
    rng = np.random.default_rng(1)
    t = small["t"].to_numpy() + rng.uniform(-0.01, 0.01, len(small))
    keep = np.ones(len(t), bool)
    keep[20:30] = False                        # 5.5 s gap: 11 x the median
    keep[60:63] = False                        # 2 s: 4 x the median, no gap
    rec = small.assign(t=t)[keep]
    assert len(data.validate(rec.reset_index(drop=True))) == keep.sum()   # gaps are no error
    rep = data.time_report(rec["t"])
    assert rep.median_dt == pytest.approx(0.5, abs=0.02)
    assert len(rep.gaps) == 1
    start, end, length = rep.gaps[0]
    assert (start, end) == (t[19], t[30]) and length == pytest.approx(t[30] - t[19])
    assert rep.longest_gap == length
    dt = np.diff(rec["t"].to_numpy())
    assert rep.jitter == pytest.approx(np.std(dt[dt < 5.0]) / rep.median_dt)  # 2 s step counts
    only_noise = data.time_report(t[:20])      # uniform +-0.01 s: std(dt) = 0.01 sqrt(2/3) s
    assert only_noise.gaps == [] and 0.008 < only_noise.jitter < 0.025
    assert len(data.time_report(rec["t"], gap_factor=3.5).gaps) == 2
    assert "1 gap(s)" in str(rep)


def test_time_report_edge_cases():
    assert np.isnan(data.time_report([3.0]).median_dt)
    with pytest.raises(data.RecordError, match="strictly increasing"):
        data.time_report([0.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="gap_factor"):
        data.time_report([0.0, 1.0], gap_factor=1.0)
    assert data.GAP_FACTOR == 5.0


# ----------------------------------------------------------------------------- 4. exact timestamps

def test_epoch_timestamps_round_trip_exactly(tmp_path, small):
    t = 1.7e9 + 0.5 * np.arange(len(small))
    rec = small.assign(t=t)
    back = data.load(data.save(rec, tmp_path / "epoch.csv"))
    np.testing.assert_array_equal(back["t"].to_numpy(), t)
    assert "1700000000.5," in (tmp_path / "epoch.csv").read_text()
    # Other columns keep FLOAT_FORMAT (10 significant digits).
    np.testing.assert_allclose(back["gx"], small["gx"], rtol=1e-9)


def test_inexact_decimal_times_round_trip_exactly(tmp_path):
    rec = sim.simulate(duration=30.0, dt=0.1)         # t = k * 0.1 in binary, not 0.3 etc.
    back = data.load(data.save(rec, tmp_path / "r.csv"))
    np.testing.assert_array_equal(back["t"].to_numpy(), rec["t"].to_numpy())


def test_shipped_time_column_is_written_as_before(default):
    """Times that FLOAT_FORMAT writes exactly keep their short form: the shipped files
    regenerate byte for byte in the t column."""
    text = pd.read_csv(data.shipped("default"), usecols=["t"], dtype=str)["t"]
    assert list(data.format_frame_for_csv(default)["t"]) == list(text)
    assert data.TIME_FORMAT == "%.17g" and data.FLOAT_FORMAT == "%.10g"


# ----------------------------------------------------------------------------- 5. file errors

def test_gzip_under_a_csv_name_is_named_as_such(tmp_path, small):
    path = tmp_path / "rec.csv"
    path.write_bytes(gzip.compress(small.to_csv(index=False).encode()))
    one_line_error(lambda: data.load(path),
                   r"rec.csv: is gzip-compressed; decompress it or name it rec.csv.gz")


@pytest.mark.parametrize("suffix", [".csv.gz", ".csv.bz2", ".csv.xz"])
def test_compressed_names_are_read_transparently(tmp_path, small, suffix):
    path = data.save(small, tmp_path / f"rec{suffix}")
    np.testing.assert_allclose(data.load(path).to_numpy(), small.to_numpy(), rtol=1e-9,
                               equal_nan=True)


def test_other_compressed_or_archived_files(tmp_path, small):
    text = small.to_csv(index=False)
    (tmp_path / "b.csv").write_bytes(bz2.compress(text.encode()))
    one_line_error(lambda: data.load(tmp_path / "b.csv"), "is bz2-compressed; .* b.csv.bz2")
    with zipfile.ZipFile(tmp_path / "z.csv", "w") as z:
        z.writestr("rec.csv", text)
    one_line_error(lambda: data.load(tmp_path / "z.csv"), "is a zip archive")
    (tmp_path / "plain.csv.gz").write_text(text)
    one_line_error(lambda: data.load(tmp_path / "plain.csv.gz"),
                   "is named .gz but is not gzip-compressed")


def test_directory_is_named_as_such(tmp_path):
    (tmp_path / "records.csv").mkdir()
    one_line_error(lambda: data.load(tmp_path / "records.csv"),
                   r"records.csv: is a directory, not a record file")


@pytest.mark.parametrize("thing,kind", [([1, 2], "list"), ({"t": [0.0]}, "dict"),
                                        (np.zeros((3, 11)), "ndarray"), (None, "NoneType")])
def test_validate_wants_a_dataframe(thing, kind):
    with pytest.raises(data.RecordTypeError,
                       match=f"^record: record must be a pandas DataFrame, got {kind}$") as info:
        data.validate(thing)
    assert isinstance(info.value, TypeError) and isinstance(info.value, data.RecordError)


def test_devices_and_fifos_are_named_as_such_not_as_missing(tmp_path):
    import os
    one_line_error(lambda: data.load("/dev/null"), r"/dev/null: is not a regular file")
    os.mkfifo(tmp_path / "pipe")
    one_line_error(lambda: data.load(tmp_path / "pipe"), r"pipe: is not a regular file")
    one_line_error(lambda: data.load(tmp_path / "absent.csv"), r"absent.csv: no such file")


def test_duplicated_and_unnamed_columns_are_named_as_such(tmp_path, small):
    """pandas renames them (``gx.1``, ``Unnamed: 17``), which read as unknown columns."""
    lines = small.to_csv(index=False).splitlines()
    header = lines[0].split(",")
    header[2] = "gx"
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join([",".join(header)] + lines[1:]) + "\n")
    one_line_error(lambda: data.load(dup), r"line 1: duplicated column\(s\) \['gx'\]")
    trailing = tmp_path / "trailing.csv"
    trailing.write_text("\n".join(line + "," for line in lines) + "\n")
    one_line_error(lambda: data.load(trailing),
                   rf"line 1: column {len(header) + 1} has no name \(a comma at the end")


def test_binary_file_is_named_as_such(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_bytes(b"t,gx\n0,1\n" + bytes(range(256)))
    one_line_error(lambda: data.load(path),
                   r"rec.csv: line 3: is a binary file \(NUL byte at offset 9\)")


def test_non_utf8_and_utf16_files_are_named_as_such(tmp_path, small):
    text = small.to_csv(index=False)
    latin = tmp_path / "latin.csv"
    latin.write_bytes(text.encode() + "# Estação São José\n".encode("latin-1"))
    one_line_error(lambda: data.load(latin),
                   rf"latin.csv: line {len(small) + 2}: is not UTF-8 text \(byte 0xe7 "
                   r"at offset \d+\); save it as UTF-8")
    utf16 = tmp_path / "u16.csv"
    utf16.write_bytes(text.encode("utf-16"))
    one_line_error(lambda: data.load(utf16), "u16.csv: is UTF-16 text; save it as UTF-8")
    bom = tmp_path / "bom.csv"                    # a UTF-8 byte-order mark is fine
    bom.write_bytes(text.encode("utf-8-sig"))
    assert len(data.load(bom)) == len(small)


def test_malformed_csv_message_is_one_line(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("t,gx\n0,1\n1,2,3\n")
    one_line_error(lambda: data.load(path), "bad.csv: not a readable CSV file")


# ----------------------------------------------------------------------------- 6. short records

@pytest.mark.parametrize("n,short", [(1, True), (19, True), (20, False), (121, False)])
def test_too_short(small, n, short):
    rec = small.iloc[:n]
    assert data.too_short(rec["t"]) is short and data.too_short(rec) is short
    assert len(data.validate(rec)) == n              # short records still validate
    assert data.MIN_SAMPLES == 20
    assert data.too_short(rec, min_samples=n) is False
