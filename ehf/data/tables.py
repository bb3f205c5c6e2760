"""CSV text of a frame, the same bytes as pandas' ``to_csv``, a few times faster.

Writing ``estimates.csv`` of a 24-hour record through :meth:`pandas.DataFrame.to_csv` took
longer than running the filters on it several times over: pandas formats each of its 7.8
million cells in a call of its own. :func:`write_csv` formats a whole row with one ``%``
(one format string for the row) and looks at the few rows that hold a NaN cell by cell.
Its text is pandas' own for the frames it takes (float64, integer, boolean and string
columns, the cases ``tests/test_tables.py`` compares byte for byte); any other frame is
handed to pandas, so the output never depends on which path wrote it.
"""

from __future__ import annotations

import io

import numpy as np
import pandas as pd

#: Rows formatted per block (bounds the text held in memory at once).
BLOCK = 65536


def _quote(s):
    """A field as the csv module's minimal quoting writes it."""
    if any(c in s for c in ',"\r\n'):
        return '"' + s.replace('"', '""') + '"'
    return s


def _columns(frame, float_format):
    """Per column ``(format token, block, values if float else None)``, where
    ``block(sl)`` gives the column's cells in rows ``sl`` as a list (made a block at a
    time: the whole column as Python objects would cost more memory than the frame); or
    None where pandas must write the frame."""
    out = []
    for name in frame.columns:
        col = frame[name]
        dtype = col.dtype
        if dtype == np.float64:
            values = col.to_numpy()
            out.append((float_format, lambda sl, v=values: v[sl].tolist(), values))
        elif dtype == np.bool_:
            values = col.to_numpy()
            out.append(("%s", lambda sl, v=values: ["True" if b else "False"
                                                    for b in v[sl].tolist()], None))
        elif isinstance(dtype, np.dtype) and dtype.kind in "iu":
            values = col.to_numpy()
            out.append(("%d", lambda sl, v=values: v[sl].tolist(), None))
        elif dtype == object or pd.api.types.is_string_dtype(dtype):
            if col.isna().any() or (dtype == object and not all(
                    type(v) is str for v in col.to_numpy())):
                return None
            out.append(("%s", lambda sl, c=col: [_quote(v) for v in c.iloc[sl].tolist()],
                        None))
        else:
            return None
    return out


def write_csv(frame, fh, float_format):
    """Write ``frame`` as CSV text to the binary file ``fh``, as
    ``frame.to_csv(fh, index=False, float_format=float_format)`` writes it.

    Parameters
    ----------
    frame : pandas.DataFrame
    fh : binary file
    float_format : str
        A ``%`` format for the float64 columns, e.g. ``"%.10g"``; NaN is written as an
        empty cell, as pandas writes it.
    """
    columns = _columns(frame, float_format) if float_format and frame.shape[1] else None
    if columns is None:
        text = io.StringIO()
        frame.to_csv(text, index=False, float_format=float_format)
        fh.write(text.getvalue().encode("utf-8"))
        return
    fh.write((",".join(_quote(str(c)) for c in frame.columns) + "\n").encode("utf-8"))
    row_format = ",".join(token for token, _, _ in columns) + "\n"
    floats = [values for _, _, values in columns if values is not None]
    for start in range(0, len(frame), BLOCK):
        sl = slice(start, start + BLOCK)
        rows = zip(*(block(sl) for _, block, _ in columns))
        missing = (np.isnan(np.column_stack([f[sl] for f in floats])).any(axis=1) if floats
                   else np.zeros(len(frame.index[sl]), dtype=bool))
        if not missing.any():
            text = "".join([row_format % row for row in rows])
        else:
            text = "".join([_with_missing(row, columns) if gap else row_format % row
                            for row, gap in zip(rows, missing.tolist())])
        fh.write(text.encode("utf-8"))


def _with_missing(row, columns):
    """A row that holds a NaN, cell by cell (NaN as an empty cell)."""
    return ",".join("" if values is not None and v != v else token % v
                    for v, (token, _, values) in zip(row, columns)) + "\n"
