"""The result store of a campaign: a folder of Parquet parts, appended to, never rewritten.

Layout of a store folder::

    DIR/ehf-store.json             what this folder is (refused if absent from a non-empty folder)
    DIR/parts/part-<ns>-<id>.parquet   one part per batch of finished runs
    DIR/parts/.part-...tmp-<random>  a part being written (never read)

A part is written to a hidden temporary name, flushed to disk and renamed into place,
so it is whole or absent: the final name *is* the completion marker, and a reader lists
only final names. Appending is one new file; nothing already written is touched. A
SIGKILL can therefore lose only the runs whose part was not yet renamed.

Every row is one run x filter x state (:data:`COLUMNS`); a *configuration* is everything
that defines a run but the seed (scenario, duration, filter, options), hashed into
``config``. ``(config, seed)`` is stored at most once: the campaign never submits a key
it has read, and :meth:`Store.read` keeps only the first part (in the order written)
that holds a key, as a guard against two writers or an interrupted :meth:`Store.compact`.
"""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ehf.data.files import atomic_file, fsync_dir
from ehf.version import __version__
from ehf.studies.plan import KEY

#: The format this module writes; a store of another format is refused.
FORMAT = "ehf-campaign-store/1"
MARKER = "ehf-store.json"

#: The columns of every part, in order. Metrics are NaN where a filter did not finish.
SCHEMA = pa.schema([
    ("config", pa.string()),        # hash of everything but the seed (Run.config_key)
    ("seed", pa.int64()),
    ("scenario", pa.string()),      # a name of ehf.models.cbers2.simulate.SCENARIOS, or "custom"
    ("duration", pa.float64()),     # s
    ("filter", pa.string()),
    ("gamma", pa.float64()),
    ("S_bar", pa.string()),         # a name of ehf.models.cbers2.tuning.S_BAR, or the values as JSON
    ("infeasible", pa.string()),    # the Eq. 15 policy
    ("options", pa.string()),       # every option, as JSON (ehf.runs.options.Options.as_dict)
    ("engine", pa.string()),
    ("state", pa.string()),
    ("rmse", pa.float64()),
    ("mse_over_P", pa.float64()),
    ("mean_P", pa.float64()),
    ("feasible_share", pa.float64()),
    ("nominal_share", pa.float64()),
    ("energy_ratio", pa.float64()),
    ("status", pa.string()),        # "ok", "diverged" (stopped: FilterError) or "failed" (raised)
    ("error", pa.string()),         # why it stopped or raised; "" when ok
    ("kernel_s", pa.float64()),     # s in the filter itself (ehf.runs.pipeline.run_arrays)
    ("run_s", pa.float64()),        # s of the whole run (record, every filter, scores)
    ("worker", pa.string()),        # where it ran
    ("finished", pa.float64()),     # Unix time the run finished
])
COLUMNS = tuple(SCHEMA.names)
#: Columns that differ between two computations of the same run (time, place).
VOLATILE = ("kernel_s", "run_s", "worker", "finished")
STATUSES = ("ok", "diverged", "failed")


class StoreError(ValueError):
    """A folder that is not a store of this format, or a part that cannot be read."""


class Store:
    """A campaign's result store in folder ``path`` (created on first write).

    Parameters
    ----------
    path : str or Path
        The store folder. An existing non-empty folder must be a store
        (:data:`MARKER`); anything else is refused with :class:`StoreError`.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.parts = self.path / "parts"
        marker = self.path / MARKER
        # Listed before the marker is looked for: a store being created by another process
        # holds only the marker's temporary file until the marker exists, and its parts
        # folder only after that.
        names = [p.name for p in self.path.iterdir()] if self.path.is_dir() else []
        if marker.exists():
            try:
                content = json.loads(marker.read_text())
            except (OSError, ValueError) as exc:
                raise StoreError(f"{marker}: unreadable ({exc})") from None
            if not isinstance(content, dict):
                raise StoreError(f"{marker}: not a store marker (a JSON object with its "
                                 f"format), but {json.dumps(content)[:40]}")
            found = content.get("format")
            if found != FORMAT:
                raise StoreError(f"{self.path}: a store of format {found!r}, not {FORMAT!r}")
        elif (self.path.exists() and not self.path.is_dir()) or any(
                not n.startswith(f".{MARKER}.") for n in names):
            raise StoreError(f"{self.path}: exists and is not an ehf campaign store "
                             f"(no {MARKER}); give an empty or new folder")

    def _create(self):
        # The marker first: a folder with anything in it is a store from then on.
        self.path.mkdir(parents=True, exist_ok=True)
        marker = self.path / MARKER
        if not marker.exists():
            with atomic_file(marker) as fh:
                fh.write(json.dumps({"format": FORMAT, "ehf": __version__}).encode())
        self.parts.mkdir(exist_ok=True)

    def prepare(self):
        """Make the store ready for this version of ehf to add runs to, or refuse at once
        (:class:`StoreError`, one line): a folder it cannot write (found before a cluster
        starts, not after the first results), or a store another version of ehf wrote
        (its runs would mix with this version's in one table; reading it stays possible).
        """
        try:
            self._create()
            probe = self.parts / f".probe-{uuid.uuid4().hex[:8]}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise StoreError(f"{self.path}: cannot write the store here "
                             f"({exc.strerror or exc})") from None
        written_by = json.loads((self.path / MARKER).read_text()).get("ehf")
        if written_by != __version__:
            raise StoreError(f"{self.path}: a store written by "
                             f"{'ehf ' + written_by if written_by else 'an earlier ehf'}; "
                             f"this is ehf {__version__}, whose runs may differ: give a new "
                             f"folder (reading it, Store(path).read() or campaign.summary, "
                             f"still works)")

    # ------------------------------------------------------------------ writing

    def append(self, rows):
        """Write ``rows`` (a list of dicts with :data:`COLUMNS`, or a DataFrame) as one new
        part, whole or not at all. Returns its path (None for no rows)."""
        table = _table(rows)
        if table.num_rows == 0:
            return None
        self._create()
        name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        final = self.parts / name
        with atomic_file(final) as fh:
            pq.write_table(table, fh)
        fsync_dir(self.parts)
        return final

    def compact(self):
        """Merge every part into one (deduplicated). A crash midway leaves the old parts
        beside the new one, which :meth:`read` deduplicates. Returns the parts merged."""
        old = self.part_paths()
        if len(old) < 2:
            return 0
        self.append(self._read(old))
        for p in old:
            p.unlink(missing_ok=True)
        fsync_dir(self.parts)
        return len(old)

    # ------------------------------------------------------------------ reading

    def part_paths(self):
        """The complete parts, in the order they were written (temporary files excluded)."""
        if not self.parts.is_dir():
            return []
        return sorted(self.parts.glob("part-*.parquet"))

    def read(self, columns=None):
        """Every stored row, each ``(config, seed)`` once, as a pandas DataFrame.

        Parameters
        ----------
        columns : sequence of str, optional
            Only these columns (the key columns are always read).
        """
        return self._read(self.part_paths(), columns)

    def _read(self, paths, columns=None):
        cols = None if columns is None else list(dict.fromkeys([*KEY, *columns]))
        frames = []
        for i, p in enumerate(paths):
            try:
                t = pq.read_table(p, columns=cols, schema=SCHEMA)
            except (OSError, pa.ArrowException) as exc:
                raise StoreError(f"{p}: unreadable part ({exc})") from None
            frames.append(t.to_pandas().assign(_part=i))
        if not frames:
            empty = SCHEMA.empty_table().to_pandas()
            return empty if cols is None else empty[cols]
        import pandas as pd
        rows = pd.concat(frames, ignore_index=True)
        return dedupe(rows).drop(columns="_part").reset_index(drop=True)

    def keys(self):
        """The set of stored ``(config, seed)``."""
        rows = self.read(columns=KEY)
        return set(zip(rows["config"], rows["seed"].astype(int)))

    def __len__(self):
        return len(self.keys())


def dedupe(rows):
    """Keep, for each ``(config, seed)``, only the rows of the first part (``_part``) holding it.

    A run's rows always travel together in one part, so this keeps whole runs.
    """
    if rows.empty:
        return rows
    first = rows.groupby(list(KEY), sort=False)["_part"].transform("min")
    return rows[rows["_part"] == first]


def _table(rows):
    import pandas as pd
    if isinstance(rows, pd.DataFrame):
        missing = [c for c in COLUMNS if c not in rows]
        if missing:
            raise ValueError(f"rows lack the store columns {missing}")
        return pa.Table.from_pandas(rows[list(COLUMNS)], schema=SCHEMA, preserve_index=False)
    rows = list(rows)
    missing = sorted({c for row in rows for c in COLUMNS if c not in row},
                     key=COLUMNS.index)
    if missing:
        raise ValueError(f"rows lack the store columns {missing}")
    # Straight from the dicts: a campaign writes a part per batch of results, and going
    # through a DataFrame cost 20x as much (2 ms a task, on the client's core).
    return pa.Table.from_pylist(rows, schema=SCHEMA)
