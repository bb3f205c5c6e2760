"""Figures: the analogues of the paper's Figures 2-6, and true errors with 3-sigma bands.

Every function takes the ``estimates`` frame of :func:`ehf.runs.pipeline.compare` (filters
stacked, columns of ``estimates.csv``), optionally the record for the truth, and returns
a matplotlib Figure. One colour per filter throughout.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ehf.filters import registry
from ehf.models.cbers2 import DSS1_BORESIGHT, DSS2_BORESIGHT, STATE, SYMBOLS, UNITS

#: Each filter's colour, label, short name (in panel notes, where the legend has already
#: said what they are) and line style, and the truth's: from :mod:`ehf.filters.registry`.
COLORS, LABELS, SHORT, STYLES = (registry.colors(), registry.labels(), registry.short_names(),
                                 registry.styles())
AXES = (("phi", "eps_x", "roll", "x"), ("theta", "eps_y", "pitch", "y"),
        ("psi", "eps_z", "yaw", "z"))


#: How far beyond the reference's range a panel's y-limits reach (as a share of it).
PAD = 0.6
#: Points per drawn line: a longer one is drawn as a min/max envelope of ``BUCKETS``
#: buckets (:func:`envelope`), two points each: more than a saved panel's pixel columns
#: (about 500 at 110 dpi), so the drawn line looks the same, while drawing it costs the
#: same for an hour's record as for a day's (a day's full lines took 10 s of figures).
BUCKETS = 600


def _edges(n, buckets):
    """Bucket edges of ``n`` samples: ``buckets`` equal runs, or one sample each when
    ``n <= 2 * buckets`` (a line that short is drawn whole)."""
    return np.arange(n + 1) if n <= 2 * buckets else np.linspace(0, n, buckets + 1).astype(int)


def _chunks(y, edges, lead=0):
    """Each bucket's samples (and the ``lead`` samples before it) as the rows of one array:
    ``(index, values)``, each ``(buckets, width)``; short rows repeat their last sample."""
    start = np.maximum(edges[:-1] - lead, 0)
    width = (edges[1:] - start).max()
    idx = np.minimum(start[:, None] + np.arange(width), edges[1:, None] - 1)
    return idx, y[idx]


def envelope(x, y, buckets=BUCKETS):
    """A line's min/max envelope: for each of ``buckets`` equal runs of samples, its
    smallest and largest value (in time order), so that a drawn peak stays a peak.

    Parameters
    ----------
    x, y : ndarray, (N,)
    buckets : int

    Returns
    -------
    x, y : ndarray
        Unchanged when ``N <= 2 * buckets``; else ``2 * buckets`` points. Buckets whose
        values are all NaN stay NaN (a gap in the line).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n = x.size
    if n <= 2 * buckets:
        return x, y
    idx, chunk = _chunks(y, _edges(n, buckets))
    finite = np.isfinite(chunk)
    some = finite.any(axis=1)
    lo_i = np.where(some, np.nanargmin(np.where(finite, chunk, np.inf), axis=1), 0)
    hi_i = np.where(some, np.nanargmax(np.where(finite, chunk, -np.inf), axis=1), 0)
    first, second = np.minimum(lo_i, hi_i), np.maximum(lo_i, hi_i)
    rows = np.arange(buckets)
    xs = np.column_stack([x[idx[rows, first]], x[idx[rows, second]]]).ravel()
    ys = np.column_stack([chunk[rows, first], chunk[rows, second]])
    ys[~some] = np.nan
    return xs, ys.ravel()


#: A line *jitters* in a bucket when, within it (and from the sample before it), it moves
#: over more than this share of its panel's height: its envelope there is a vertical bar,
#: and a run of such bars is a solid block that hides whatever lies beneath.
JITTER = 0.25
#: The running means a jittering line may be drawn as, in minutes (:func:`traces`): the
#: shortest that is *calm*, ...
WINDOWS = (1.0, 2.0, 5.0, 10.0)
#: ... whose median step from point to point is at most this share of the panel's height
#: (a 1-min mean that still swings over the panel within a minute is a block of strokes).
CALM = 0.02
#: The longest window as a share of the record's span.
LONGEST = 0.1
#: :func:`trace`'s window when none is given (minutes).
WINDOW = WINDOWS[0]


class Trace(NamedTuple):
    """A series as :func:`trace` draws it: the line ``(x, y)``, the envelope's points with
    ``y`` the running mean where ``smoothed``; ``lo`` and ``hi``, the series' smallest and
    largest value within the mean's window (centred on each point's bucket) where
    ``smoothed``, NaN elsewhere (there the line itself shows them); the ``window`` of the
    mean, in units of x."""

    x: np.ndarray
    y: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    smoothed: np.ndarray
    window: float

    @property
    def calmness(self):
        """The median step of the drawn mean between neighbouring smoothed points (0 when
        nothing is smoothed): compared with :data:`CALM` of the panel's height."""
        both = self.smoothed[1:] & self.smoothed[:-1]
        steps = np.abs(np.diff(self.y))[both]
        steps = steps[np.isfinite(steps)]
        return float(np.median(steps)) if steps.size else 0.0


def _spans(mask):
    """Starts and (exclusive) ends of the runs of True in ``mask``."""
    edge = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    return np.flatnonzero(edge == 1), np.flatnonzero(edge == -1)


def _without_short_runs(mask, shortest):
    """``mask`` with its gaps shorter than ``shortest`` closed, then its runs shorter than
    ``shortest`` dropped: a line drawn as its mean is not cut into pieces, and a brief
    jitter (a transient) is drawn as it is, a spike the reader can read."""
    n = mask.size
    gaps = _spans(~mask)
    inner = (gaps[0] > 0) & (gaps[1] < n) & (gaps[1] - gaps[0] < shortest)
    mask = mask | _filled(n, gaps[0][inner], gaps[1][inner])
    starts, ends = _spans(mask)
    keep = ends - starts >= shortest
    return _filled(n, starts[keep], ends[keep])


def _filled(n, starts, ends):
    """A mask of ``n`` that is True in ``[starts, ends)``."""
    step = np.zeros(n + 1, dtype=np.int64)
    np.add.at(step, starts, 1)
    np.add.at(step, ends, -1)
    return np.cumsum(step[:-1]) > 0


class _Buckets(NamedTuple):
    """What :func:`trace` needs of a series whatever the window: its envelope, and per
    bucket its range (from the sample before it), sum and count of finite values, centre."""
    x: np.ndarray                 # the envelope
    y: np.ndarray
    which: np.ndarray             # each envelope point's bucket
    lo: np.ndarray
    hi: np.ndarray
    sums: np.ndarray
    counts: np.ndarray
    centre: np.ndarray
    per_x: float                  # buckets per unit of x


def _buckets(x, y, buckets):
    """A series' :class:`_Buckets`, ``buckets`` of them (one a sample when it is short)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ex, ey = envelope(x, y, buckets)
    n = y.size
    if n < 2:
        return _Buckets(ex, ey, *(np.zeros(0),) * 6, 0.0)
    edges = _edges(n, buckets)
    nb = edges.size - 1
    _, chunk = _chunks(y, edges, lead=1)
    finite = np.isfinite(chunk)
    empty = ~finite.any(axis=1)
    lo = np.where(finite, chunk, np.inf).min(axis=1)
    hi = np.where(finite, chunk, -np.inf).max(axis=1)
    lo[empty] = hi[empty] = np.nan
    good = np.isfinite(y)
    sums = np.add.reduceat(np.where(good, y, 0.0), edges[:-1])
    counts = np.add.reduceat(good.astype(float), edges[:-1])
    centre = np.add.reduceat(x, edges[:-1]) / np.diff(edges)
    which = np.repeat(np.arange(nb), 2) if n > 2 * buckets else np.arange(n)
    return _Buckets(ex, ey, which, lo, hi, sums, counts, centre,
                    nb / (x[-1] - x[0]) if x[-1] > x[0] else 0.0)


def _trace(b, height, window, jitter=JITTER):
    """:func:`trace` of a series' :func:`_buckets`."""
    nan = np.full(b.x.size, np.nan)
    plain = Trace(b.x, b.y, nan, nan, np.zeros(b.x.size, dtype=bool), window)
    nb = b.lo.size
    if not nb or not height > 0:
        return plain
    with np.errstate(invalid="ignore"):
        jittery = (b.hi - b.lo) > jitter * height            # NaN: False
    k = max(1, int(round(window * b.per_x)))
    k = min(k | 1, nb if nb % 2 else nb - 1)                 # odd, so the window is centred
    ones = np.ones(k)
    share = np.convolve(jittery, ones, "same") / np.convolve(np.ones(nb), ones, "same")
    smooth = _without_short_runs(share > 0.5, 2 * k)
    if not smooth.any():
        return plain
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.convolve(b.sums, ones, "same") / np.convolve(b.counts, ones, "same")
    lo, hi = _rolling(b.lo, k, np.fmin), _rolling(b.hi, k, np.fmax)   # over the same window
    s = smooth[b.which] & np.isfinite(b.y)                   # a gap stays a gap
    y = b.y.copy()
    y[s] = np.interp(b.x[s], b.centre, mean)
    return Trace(b.x, y, np.where(s, lo[b.which], np.nan), np.where(s, hi[b.which], np.nan),
                 s, window)


def _rolling(values, k, reduce):
    """``reduce`` (``np.fmin`` or ``np.fmax``: NaN only where all are) over the centred
    windows of ``k`` (odd) neighbours."""
    from numpy.lib.stride_tricks import sliding_window_view
    padded = np.pad(values, k // 2, constant_values=np.nan)
    return reduce.reduce(sliding_window_view(padded, k), axis=1)


def trace(x, y, height, buckets=BUCKETS, window=WINDOW, jitter=JITTER):
    """How a series is drawn on a panel ``height`` tall: its :func:`envelope` where that
    reads as a line; where it jitters (most buckets within about ``window`` of x move over
    more than ``jitter * height``, :data:`JITTER`, for at least two windows), its running
    mean over that window, with its min/max over the same window to fill beside it. All
    in numpy on the buckets: beyond one pass over the samples, the cost does not grow with
    them.

    Parameters
    ----------
    x, y : ndarray, (N,)
        ``x`` increasing (minutes in the figures).
    height : float
        The panel's y-range.
    buckets : int
    window : float
        In units of ``x``; at least one bucket.
    jitter : float

    Returns
    -------
    Trace
        At most ``2 * buckets`` points (``N`` when ``N <= 2 * buckets``).
    """
    return _trace(_buckets(x, y, buckets), height, window, jitter)


def traces(series, buckets=BUCKETS, windows=WINDOWS, calm=CALM, longest=LONGEST):
    """:func:`trace` of several series with one window for all, so that one legend entry
    says what every panel's smoothed lines are: the shortest of ``windows`` (at most
    ``longest`` of the longest series' span, and at least the first) at which every
    smoothed line is calm (its :attr:`Trace.calmness` at most ``calm`` of its panel's
    height), else the longest tried.

    Parameters
    ----------
    series : list of (x, y, height)

    Returns
    -------
    list of Trace
    """
    stats = [(_buckets(x, y, buckets), height) for x, y, height in series]
    span = max((float(np.ptp(b.x)) for b, _ in stats if b.x.size), default=0.0)
    tried = [w for w in windows if w <= longest * span] or list(windows[:1])
    for window in tried:
        drawn = [_trace(b, height, window) for b, height in stats]
        if all(tr.calmness <= calm * height for tr, (_, height) in zip(drawn, stats)):
            break
    return drawn


def band_envelope(minutes, sig3, buckets=BUCKETS):
    """A ±3√P band's upper edge, reduced by the bucket maximum (the band never shrinks):
    ``(x, top)``, unchanged when ``N <= 2 * buckets``."""
    n = minutes.size
    if n <= 2 * buckets:
        return minutes, sig3
    edges = np.linspace(0, n, buckets + 1).astype(int)
    top = np.maximum.reduceat(np.where(np.isfinite(sig3), sig3, 0.0), edges[:-1])
    x = np.column_stack([minutes[edges[:-1]], minutes[edges[1:] - 1]]).ravel()
    return x, np.repeat(top, 2)


def _figure(nrows, ncols, **kw):
    import matplotlib.pyplot as plt
    return plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 2.6 * nrows), squeeze=False,
                        constrained_layout=True, **kw)


def _minutes(t, t0):
    return (np.asarray(t, dtype=float) - t0) / 60.0


def _groups(estimates):
    return [(name, g) for name, g in estimates.groupby("filter", sort=False)]


def robust_range(reference, floor):
    """(low, high) around the values that set the scale: their 0.5-99.5 % range, padded by
    :data:`PAD` of it and by at least ``floor``."""
    values = np.concatenate([np.asarray(v, dtype=float).ravel() for v in reference])
    values = values[np.isfinite(values)]
    if not values.size:
        return -floor, floor
    lo, hi = np.percentile(values, [0.5, 99.5])
    pad = max(PAD * (hi - lo), floor)
    return lo - pad, hi + pad


def _limit(ax, lo, hi, unit, curves, more=()):
    """Fix the y-limits and say, above the panel (off the data), which curves run off them
    and how far, then the ``more`` notes (:func:`coincidence_notes`): right-aligned over
    the panel's top edge, one a line (:func:`panel_notes`), the panel's title on the left."""
    ax.set_ylim(lo, hi)
    notes = offscale_notes(lo, hi, unit, curves) + list(more)
    if notes:
        # As the panel's right title: the constrained layout makes room for its lines.
        ax.set_title("\n".join(notes), loc="right", fontsize=7, color="0.25",
                     linespacing=1.1, gid="panel notes")
    return notes


def panel_notes(ax):
    """The notes :func:`_limit` wrote above ``ax``, one a line."""
    text = ax.get_title(loc="right")
    return text.splitlines() if text else []


def _title(ax, text, **kw):
    """A panel's title, on the left: the right of the top edge is for its notes (:func:`_limit`)."""
    ax.set_title(text, loc="left", fontsize=10, **kw)


#: The sun sensors' windows' shades (as the explorer's atlas draws them) and their labels.
WINDOW_SHADES = {"dss1": "#f2c14e", "dss2": "#f78154"}
WINDOW_ALPHA = 0.18


def shade_windows(ax, windows):
    """Shade the spans in which each sun sensor sees the sun (``{column: [(start, end)]}``
    in minutes, :func:`ehf.data.sensor_windows`), under everything else, each as one
    artist per span with ``gid`` "window <column>"."""
    for name, spans in windows.items():
        for a, b in spans:
            ax.axvspan(a, b, color=WINDOW_SHADES.get(name, "0.8"), alpha=WINDOW_ALPHA, lw=0,
                       zorder=0, gid=f"window {name}")


def window_handles(windows):
    """Legend handles for :func:`shade_windows`' shades: one per sensor that saw the sun."""
    from matplotlib.patches import Patch
    return [Patch(color=WINDOW_SHADES.get(name, "0.8"), alpha=WINDOW_ALPHA, lw=0,
                  label=f"{name.upper()} sees the sun") for name, spans in windows.items()
            if spans]


def _windows(record, t0):
    """The record's sun-sensor windows in minutes from ``t0`` (CBERS-2's DSS columns), or {}."""
    if record is None or not {"dss1", "dss2"} <= set(record.columns) or not len(record):
        return {}
    from ehf import data
    shift = (float(record["t"].iloc[0]) - t0) / 60.0
    return {k: [(a + shift, b + shift) for a, b in v]
            for k, v in data.sensor_windows(record, ("dss1", "dss2")).items()}


#: The figure legend's font size, and a label's width per character in it (a generous
#: average of DejaVu Sans'), for :func:`_legend_columns`.
LEGEND_SIZE = 8
_CHAR_EM = 0.6


def _legend_columns(labels, width_pt, size=LEGEND_SIZE):
    """The most columns (at most 8) in which a legend of ``labels`` fits in ``width_pt``
    points, its entries filled column by column as matplotlib fills them; estimated from
    the labels' lengths, so that finding it costs no drawing."""
    entry = (2.0 + 0.8 + 2.0) * size                  # handle, its pad, the column spacing
    widths = np.array([entry + _CHAR_EM * size * len(label) for label in labels])
    for ncol in range(min(len(labels), 8), 1, -1):
        rows = -(-len(labels) // ncol)
        ncol_used = -(-len(labels) // rows)
        if sum(widths[c * rows:(c + 1) * rows].max() for c in range(ncol_used)) <= width_pt:
            return ncol_used
    return 1


def _figure_legend(fig, handles, labels=None, ncol=None):
    """One legend for the whole figure, above its panels (off the data), in as few rows
    as fit the figure's width (:func:`_legend_columns`)."""
    labels = [h.get_label() for h in handles] if labels is None else labels
    ncol = ncol or _legend_columns(labels, 0.97 * 72 * fig.get_figwidth())
    return fig.legend(handles, labels, loc="outside upper center", fontsize=LEGEND_SIZE,
                      frameon=False, ncol=ncol)


def offscale_notes(lo, hi, unit, curves):
    """One note per value at which curves leave ``[lo, hi]``: "SOEHF off scale: up to 4e+03
    deg/h"; curves that leave it at the same value (to 3 digits) share a note.

    Parameters
    ----------
    lo, hi : float
    unit : str
    curves : iterable of (filter name, values)
    """
    worst = {}
    for name, values in curves:
        values = np.asarray(values, dtype=float)
        values = values[np.isfinite(values)]
        if values.size and (values.max() > hi or values.min() < lo):
            worst.setdefault(f"{values[np.argmax(np.abs(values))]:.3g}", []).append(SHORT[name])
    return [f"{', '.join(names)} off scale: up to {value} {unit}"
            for value, names in worst.items()]


def reference_filters(names):
    """Of the filters ``names`` shown, those that set a panel's scale: the EKF when it ran,
    else every filter (the figures here and the explorer's)."""
    names = list(names)
    return ["ekf"] if "ekf" in names else names


def noted_filters(names):
    """Of the filters ``names`` shown, those whose excursions off scale a panel's notes name:
    every filter but the EKF when it ran (it is the reference: it sets the scale, and what
    of it is cut, its initial transient, is cut on purpose); every filter when it did not
    (they all set it)."""
    names = list(names)
    return [n for n in names if n != "ekf"] if "ekf" in names else names


def _reference(estimates):
    return reference_filters(n for n, _ in _groups(estimates))


def _noted(estimates):
    return noted_filters(n for n, _ in _groups(estimates))


def pale(color, share=0.15):
    """``color`` at ``share`` of its strength over white, as an opaque colour: a fill in it
    looks the same over a sun-sensor window's shade as off it (a translucent one blends
    with the shade into a colour no filter and no legend swatch has)."""
    from matplotlib.colors import to_rgb
    return tuple(1.0 - share * (1.0 - c) for c in to_rgb(color))


def _band_look(name, filled):
    """How ``name``'s +-3 sqrt(P) band is drawn: keywords of ``fill_between`` for the
    ``filled`` filter (the first reference, the EKF when it ran), an opaque pale fill in its
    colour (:func:`pale`); keywords of ``plot`` for every other one, its two edges in its
    colour and line style, wider the lower its z-order, so that where two bands coincide
    the one below shows on both sides of the one on top. Every band lies under every error
    curve. (Translucent fills of every band would blend into grey, a colour no filter has.)"""
    color, style = COLORS[name], STYLES[name]
    if name == filled:
        return dict(facecolor=pale(color), edgecolor="none", lw=0, zorder=0.5)
    return dict(color=color, ls=style["ls"], zorder=style["zorder"] - 1,
                lw=0.8 + 2.0 * max(0.0, 2.5 - style["zorder"]))


def _band(ax, minutes, band, name, filled):
    """Draw ``name``'s band ``+-band`` against ``minutes`` (:func:`_band_look`), as one
    artist with ``gid`` "band <name>"; returns its legend handle, a patch that looks like
    it: filled for ``filled``, outlined in the line's colour and style for the others."""
    from matplotlib.patches import Patch
    look = _band_look(name, filled)
    label = f"±3√P {LABELS[name]}"
    minutes, band = band_envelope(minutes, band)
    if name == filled:
        ax.fill_between(minutes, -band, band, gid=f"band {name}", **look)
        return Patch(label=label, **look)
    ax.plot(np.concatenate([minutes, [np.nan], minutes]),
            np.concatenate([band, [np.nan], -band]), gid=f"band {name}", **look)
    return Patch(facecolor="none", edgecolor=look["color"], ls=look["ls"], lw=look["lw"],
                 label=label)


#: Each filter's hatch for the spread of a jittering line (:func:`trace`): hatches, unlike
#: translucent fills, stay apart where two filters' spreads coincide (as the EHF's and the
#: SOEHF's do), each in its filter's colour and direction.
HATCHES = dict(zip(registry.NAMES, ("||||", "////", "\\\\\\\\", "----", "++++", "xxxx")))
#: How strongly a spread's hatch is drawn.
SPREAD_ALPHA = 0.45
#: Two filters *coincide* on a panel when they are never further apart than this share of
#: its height: the one on top hides the other, and a note says so (:func:`coincidence_notes`).
COINCIDE = 0.01


def line_look(name, **over):
    """``name``'s line style (:data:`STYLES`, with ``over``), wider the lower its z-order
    below the SOEHF's (as its band, :func:`_band_look`), so that where it coincides with a
    filter drawn over it, it shows on both sides of that one's line."""
    style = dict(STYLES[name], **over)
    style["lw"] = style["lw"] + 1.2 * max(0.0, 2.5 - style["zorder"])
    return style


def _spread_look(name):
    return dict(facecolor="none", edgecolor=COLORS[name], hatch=HATCHES.get(name, "...."),
                lw=0, alpha=SPREAD_ALPHA, zorder=0.7)


def spread_handle(name, window=WINDOW):
    """The legend's swatch for ``name``'s hatched spread: a patch drawn as the spread is,
    saying what its line is there."""
    from matplotlib.patches import Patch
    return Patch(label=f"{SHORT[name]} jittering: {window:g}-min mean, min–max hatched",
                 **_spread_look(name))


def _draw_traces(jobs, **over):
    """Draw filters' series on their panels, one window for all (:func:`traces`): each
    ``(ax, name, minutes, values, height)`` as its line and, where it jitters, its spread
    hatched in its colour under every line (one artist, ``gid`` "spread <name>").

    Returns
    -------
    list of Trace, in the order of ``jobs``; dict
        The spreads' legend handles (:func:`spread_handle`) by filter, in drawing order.
    """
    drawn = traces([(m, y, height) for _, _, m, y, height in jobs])
    handles = {}
    for (ax, name, _, _, _), tr in zip(jobs, drawn):
        ax.plot(tr.x, tr.y, color=COLORS[name], label=LABELS[name], **line_look(name, **over))
        if tr.smoothed.any():
            ax.fill_between(tr.x, tr.lo, tr.hi, gid=f"spread {name}", **_spread_look(name))
            handles.setdefault(name, spread_handle(name, tr.window))
    return drawn, handles


def _apart(a, b):
    """The largest distance between two series ``(t, y)`` at their common times (inf when
    they have none)."""
    (ta, ya), (tb, yb) = a, b
    if ta.size == tb.size and np.array_equal(ta, tb):
        d = np.abs(ya - yb)
    else:
        _, i, j = np.intersect1d(ta, tb, assume_unique=True, return_indices=True)
        d = np.abs(ya[i] - yb[j])
    d = d[np.isfinite(d)]
    return float(d.max()) if d.size else np.inf


def coincident(series, height, share=COINCIDE):
    """The groups of filters a panel ``height`` tall cannot tell apart (never more than
    ``share`` of it apart, :data:`COINCIDE`, from the group's first): ``[(names,
    farthest apart)]``, groups of two or more only.

    Parameters
    ----------
    series : iterable of (filter name, t, values)
    height : float
    share : float
    """
    groups = []                                  # [names, (t, y) of the first, apart]
    for name, t, y in series:
        t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
        for group in groups:
            d = _apart(group[1], (t, y))
            if d <= share * height:
                group[0].append(name)
                group[2] = max(group[2], d)
                break
        else:
            groups.append([[name], (t, y), 0.0])
    return [(names, apart) for names, _, apart in groups if len(names) > 1]


def coincidence_notes(series, height, unit, share=COINCIDE):
    """Notes for the filters a panel ``height`` tall cannot tell apart (:func:`coincident`):
    "EHF, SOEHF coincide: at most 0.0012 deg/h apart", so that a reader who sees one line
    knows the other lies beneath it.

    Parameters
    ----------
    series : iterable of (filter name, t, values)
    height : float
    unit : str
    share : float
    """
    return _coincidence_text(coincident(series, height, share), unit)


def _coincidence_text(groups, unit):
    return [f"{', '.join(SHORT[n] for n in names)} coincide: at most {apart:.2g} {unit} apart"
            for names, apart in groups]


def _notes(series, lo, hi, unit, reference, noted):
    """A panel's off-scale curves (:func:`_limit`) and coincidence notes: the ``noted``
    filters' curves, but for those that coincide with a ``reference`` filter that is not
    noted, the EKF (what of them runs off scale is its excursion, cut on purpose)."""
    groups = coincident(series, hi - lo)
    silent = set(reference) - set(noted)
    as_reference = {n for names, _ in groups if set(names) & silent for n in names}
    curves = [(n, y) for n, _, y in series if n in noted and n not in as_reference]
    return curves, _coincidence_text(groups, unit)


def estimates_by_axis(estimates, record=None, axis=0):
    """Paper Figures 2-4: one axis' angle (left) and gyro bias (right), all filters and truth.

    The y-limits come from the truth and the reference filter (the EKF), so that a filter
    far off does not flatten the others; what of the other filters runs off scale is named
    above the panel (:func:`_noted`). A filter that jitters is drawn as its running mean,
    its spread hatched (:func:`traces`), and filters that coincide are named.
    """
    angle, bias, word, letter = AXES[axis]
    fig, ax = _figure(1, 2)
    t0 = float(estimates["t"].min())
    has_truth = record is not None and f"{angle}_true" in record
    groups = _groups(estimates)
    reference, noted = _reference(estimates), _noted(estimates)
    windows = _windows(record, t0)
    panels, jobs = [], []
    for a, col in zip(ax[0], (angle, bias)):
        shade_windows(a, windows)
        scale = [g[col] for name, g in groups if name in reference]
        if has_truth:
            scale.append(record[f"{col}_true"])
            a.plot(*envelope(_minutes(record["t"], t0), record[f"{col}_true"]),
                   color=COLORS["truth"], label=LABELS["truth"], **STYLES["truth"])
        lo, hi = robust_range(scale, 0.05 if col == angle else 0.2)
        series = [(name, g["t"].to_numpy(dtype=float), g[col].to_numpy(dtype=float))
                  for name, g in groups]
        jobs += [(a, name, _minutes(t, t0), y, hi - lo) for name, t, y in series]
        panels.append((a, col, lo, hi, series))
    _, spreads = _draw_traces(jobs)
    for a, col, lo, hi, series in panels:
        _limit(a, lo, hi, UNITS[col], *_notes(series, lo, hi, UNITS[col], reference, noted))
    ax[0, 0].set(ylabel=f"{SYMBOLS[angle]} [deg]", xlabel="time [min]")
    ax[0, 1].set(ylabel=f"{SYMBOLS[bias]} [deg/h]", xlabel="time [min]")
    _title(ax[0, 0], f"{word} angle")
    _title(ax[0, 1], f"gyro bias about {letter}")
    handles = _filter_handles(ax[0, 1]) + _in_order(spreads) + window_handles(windows)
    _figure_legend(fig, handles)
    return fig


def _filter_handles(ax):
    """``ax``'s labelled lines as legend handles: the filters' in the registry's order,
    then the truth."""
    handles = {h.get_label(): h for h in ax.get_legend_handles_labels()[0]}
    order = [LABELS[n] for n in registry.NAMES] + [LABELS["truth"]]
    return [handles[label] for label in order if label in handles]


def _in_order(handles):
    """``{filter: handle}`` as a list in the registry's order."""
    return [handles[n] for n in registry.NAMES if n in handles]


def P_diagonal(estimates, states=("phi", "theta", "psi")):
    """Paper Figures 5 (attitude) and 6 (biases): diagonal of P, log scale."""
    fig, ax = _figure(1, len(states))
    t0 = float(estimates["t"].min())
    for a, col in zip(ax[0], states):
        for name, g in _groups(estimates):
            a.semilogy(*envelope(_minutes(g["t"], t0), g[f"P_{col}"]), color=COLORS[name],
                       label=LABELS[name], **STYLES[name])
        unit = UNITS[col]
        a.set(title=f"P of {SYMBOLS[col]}", ylabel=f"[({unit})$^2$]", xlabel="time [min]")
    _figure_legend(fig, ax[0, -1].get_legend_handles_labels()[0])
    return fig


def _grid(n):
    """Rows and columns of a figure with one panel per state."""
    cols = min(3, n)
    return -(-n // cols), cols


def model_states(estimates, record, model):
    """A declared model's state, one panel each: every filter's estimate and the truth
    (where the record has it), in the model's units and labels."""
    rows, cols = _grid(model.n)
    fig, ax = _figure(rows, cols, sharex=True)
    t0 = float(estimates["t"].min())
    for a, col, unit, label in zip(ax.flat, model.state, model.state_units, model.labels):
        for name, g in _groups(estimates):
            a.plot(*envelope(_minutes(g["t"], t0), g[col]), color=COLORS[name],
                   label=LABELS[name], **STYLES[name])
        if record is not None and f"{col}_true" in record:
            a.plot(*envelope(_minutes(record["t"], t0), record[f"{col}_true"]),
                   color=COLORS["truth"], label=LABELS["truth"], **STYLES["truth"])
        a.set(title=label, ylabel=f"[{unit}]")
    for a in ax[-1]:
        a.set_xlabel("time [min]")
    _figure_legend(fig, ax.flat[0].get_legend_handles_labels()[0])
    return fig


def model_P(estimates, model):
    """A declared model's P diagonal, one panel per state, log scale."""
    rows, cols = _grid(model.n)
    fig, ax = _figure(rows, cols, sharex=True)
    t0 = float(estimates["t"].min())
    for a, col, unit, label in zip(ax.flat, model.state, model.state_units, model.labels):
        for name, g in _groups(estimates):
            a.semilogy(*envelope(_minutes(g["t"], t0), g[f"P_{col}"]), color=COLORS[name],
                       label=LABELS[name], **STYLES[name])
        a.set(title=f"P of {label}", ylabel=f"[({unit})$^2$]")
    for a in ax[-1]:
        a.set_xlabel("time [min]")
    _figure_legend(fig, ax.flat[0].get_legend_handles_labels()[0])
    return fig


def true_errors(estimates, record, states=STATE, clip=None, units=None, labels=None):
    """What the paper could not show: estimate minus truth, with the +-3 sqrt(P) band.

    The y range of each panel comes from the reference filter's errors and band (the EKF),
    so a diverging filter does not flatten the others, and which of the other filters runs
    off scale is named above the panel (:func:`_noted`); ``clip`` (state -> half-range)
    fixes it instead. The reference's band is filled, the others' are outlined in their
    colour and line style (:func:`_band_look`), and the legend shows each band as it is
    drawn. A filter that jitters is drawn as its running mean, its spread hatched
    (:func:`traces`), and filters that coincide are named.
    ``units`` and ``labels`` (state -> text): a declared model's; CBERS-2's by default.
    """
    units, labels = units or UNITS, labels or SYMBOLS
    rows, cols = _grid(len(states))
    fig, ax = _figure(rows, cols, sharex=True)
    t0 = float(estimates["t"].min())
    t_true = record["t"].to_numpy(dtype=float)
    groups = _groups(estimates)
    reference, noted = _reference(estimates), _noted(estimates)
    windows = _windows(record, t0)
    bands, panels, jobs = {}, [], []
    for a, col in zip(ax.flat, states):
        shade_windows(a, windows)
        series, scale = [], []
        for name, g in groups:
            t = g["t"].to_numpy(dtype=float)
            err = g[col].to_numpy(dtype=float) - np.interp(t, t_true, record[f"{col}_true"])
            band = 3 * np.sqrt(g[f"P_{col}"].to_numpy(dtype=float))
            series.append((name, t, err))
            bands[name] = _band(a, _minutes(t, t0), band, name, reference[0])
            if name in reference:
                half = t >= t[0] + 0.5 * (t[-1] - t[0])     # after the initial transient
                scale += [err[half], band[half], -band[half]]
        if clip and col in clip:
            lo, hi = -clip[col], clip[col]
        else:
            lo, hi = robust_range(scale, 1e-3)
            lim = max(abs(lo), abs(hi))
            lo, hi = -lim, lim
        jobs += [(a, name, _minutes(t, t0), err, hi - lo) for name, t, err in series]
        panels.append((a, col, lo, hi, series))
        a.axhline(0, color="grey", lw=0.5)
    _, spreads = _draw_traces(jobs, lw=0.8)
    for a, col, lo, hi, series in panels:
        _limit(a, lo, hi, units[col], *_notes(series, lo, hi, units[col], reference, noted))
        _title(a, f"error of {labels[col]}")
        a.set(ylabel=f"[{units[col]}]")
    for a in ax.flat[len(states):]:
        a.set_visible(False)
    for a in ax[-1]:
        a.set_xlabel("time [min]")
    handles = _filter_handles(ax[0, 0]) + [bands[n] for n in registry.NAMES if n in bands] + \
        _in_order(spreads) + window_handles(windows)
    _figure_legend(fig, handles)
    return fig


def provenance(record, options, engine):
    """The one-line footer of a figure: record, gamma, S_bar, Eq. 15 policy, engine, version.

    Parameters
    ----------
    record : str
        Name of the record.
    options : ehf.runs.options.Options
    engine : str
    """
    from ehf.version import __version__

    S_bar = options.S_bar if isinstance(options.S_bar, str) else "custom"
    model = "" if options.model_name == "cbers2" else f"model {options.model_name} · "
    return (f"{model}record {record} · γ = {options.gamma:.4g} · S̄ {S_bar} · Eq. 15 policy "
            f"{options.infeasible} · engine {engine} · ehf {__version__}")


def add_footer(fig, footer):
    """Write ``footer`` along the bottom edge of ``fig`` (nothing when it is None)."""
    if footer:
        # As the figure's x super-label, so that the constrained layout makes room for it.
        fig.supxlabel(footer, x=0.005, ha="left", fontsize=6.5, color="0.35")


#: The formats :func:`save_all` writes, the first the default, and its default resolution.
FORMATS = ("png", "svg", "pdf")
DPI = 110
#: Metadata that would make two runs' vector files differ by their date alone: left out.
_NO_DATE = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}


def save_all(estimates, record, out_dir, footer=None, model=None, fmt=FORMATS[0], dpi=DPI):
    """Write the Figure 2-6 analogues (and the true-error figure when there is truth) as
    PNG (or SVG, PDF).

    Parameters
    ----------
    estimates : pandas.DataFrame
    record : pandas.DataFrame or None
    out_dir : path
    footer : str, optional
        A provenance line for every figure (:func:`provenance`).
    model : optional
        A declared model (:mod:`ehf.models.declare`): its states, P and true errors, one
        panel per state, instead of CBERS-2's Figures 2-6.
    fmt : {"png", "svg", "pdf"}
        The files' format (and extension).
    dpi : float
        Resolution of a PNG (and of anything rasterised in the vector formats).

    Returns
    -------
    list of pathlib.Path
    """
    if fmt not in FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if not (isinstance(dpi, (int, float)) and 0 < dpi < float("inf")):
        raise ValueError(f"dpi must be a positive number, got {dpi!r}")
    import matplotlib
    import matplotlib.pyplot as plt
    from pathlib import Path

    matplotlib.use("Agg", force=False)
    out_dir = Path(out_dir)
    if model is not None and model.name != "cbers2":
        figures = {"states.png": model_states(estimates, record, model),
                   "P.png": model_P(estimates, model)}
        if record is not None and all(f"{c}_true" in record for c in model.state):
            figures["true_errors.png"] = true_errors(
                estimates, record, model.state, units=dict(zip(model.state, model.state_units)),
                labels=dict(zip(model.state, model.labels)))
    else:
        figures = {f"fig{2 + i}_{AXES[i][2]}.png": estimates_by_axis(estimates, record, i)
                   for i in range(3)}
        figures["fig5_attitude_P.png"] = P_diagonal(estimates, ("phi", "theta", "psi"))
        figures["fig6_bias_P.png"] = P_diagonal(estimates, ("eps_x", "eps_y", "eps_z"))
        if record is not None and "phi_true" in record:
            figures["true_errors.png"] = true_errors(estimates, record)
    paths = []
    for name, fig in figures.items():
        path = out_dir / name.replace(".png", f".{fmt}")
        add_footer(fig, footer)
        fig.savefig(path, dpi=dpi, format=fmt, metadata=_NO_DATE.get(fmt))
        plt.close(fig)
        paths.append(path)
    return paths


def frames_figure():
    """The orbital frame in the orbit plane and the DSS boresights implied by Eq. 17.

    Drawn in the x_o-z_o plane (the orbit plane), body = orbital frame at zero attitude:
    z_o points to nadir, so both DSS look up, towards zenith, tilted forward.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(6.5, 5.5), constrained_layout=True)
    ax.add_patch(Circle((0, -2.4), 1.4, color="#9ecae1"))
    ax.text(0, -1.3, "Earth", ha="center", color="#3182bd")
    arrow = dict(arrowstyle="->", lw=1.5)
    ax.annotate("", xy=(1.2, 0), xytext=(0, 0), arrowprops=arrow)
    ax.annotate("", xy=(0, -0.9), xytext=(0, 0), arrowprops=arrow)
    ax.text(1.22, -0.12, r"$x_o$ (velocity)")
    ax.text(0.05, -0.85, r"$z_o$ (nadir)")
    ax.text(-1.3, -0.12, r"$y_o = z_o \times x_o$ out of the page (−orbit normal)", fontsize=8)
    for b, name, color, dx in ((DSS1_BORESIGHT, "DSS1", "#d62728", 0.12),
                               (DSS2_BORESIGHT, "DSS2", "#2ca02c", -0.12)):
        # Plot +x right and zenith (-z) up.
        ax.annotate("", xy=(b[0], -b[2]), xytext=(0, 0),
                    arrowprops=dict(arrowstyle="->", color=color, lw=1.5))
        angle = np.degrees(np.arctan2(-b[2], b[0]))
        ax.text(b[0] + dx, -b[2] + 0.08, f"{name}\n{90 - angle:.0f}° from zenith", color=color,
                fontsize=8, ha="left" if dx > 0 else "right")
        for side in (-64, 64):
            a = np.radians(angle + side)
            ax.plot([0, 0.8 * np.cos(a)], [0, 0.8 * np.sin(a)], color=color, lw=0.6, ls=":")
    ax.set(xlim=(-1.4, 1.9), ylim=(-1.4, 1.4), aspect="equal",
           title="Orbit plane: orbital frame and DSS boresights\n(dotted: ±64° field of view)",
           xlabel=r"along $x_o$ [unit vector]", ylabel=r"along $-z_o$, zenith [unit vector]")
    return fig


def hessian_sparsity(f_hessians, h_hessians, names=STATE):
    """Which entries of each Hessian are non-zero (symbolically), one panel per component.

    ``f_hessians`` and ``h_hessians`` are lists of sympy matrices
    (``ehf.models.cbers2.derivation.expressions``); components whose Hessian is zero are left out.
    """
    import matplotlib.pyplot as plt

    sets = [(f"f_{i + 1}", m) for i, m in enumerate(f_hessians)] + \
           [(f"h_{i + 1}", m) for i, m in enumerate(h_hessians)]
    sets = [(t, m) for t, m in sets if any(e != 0 for e in m)]
    fig, axs = plt.subplots(1, len(sets), figsize=(2.6 * len(sets), 2.9), squeeze=False,
                            constrained_layout=True)
    labels = [SYMBOLS[n] for n in names]
    for ax, (title, m) in zip(axs[0], sets):
        mask = np.array([[e != 0 for e in row] for row in m.tolist()], dtype=float)
        ax.imshow(mask, cmap="Greys", vmin=0, vmax=1)
        ax.set_title(rf"$\partial^2 {title}/\partial x^2$: {int(mask.sum())} non-zero", fontsize=9)
        ax.set(xticks=range(6), yticks=range(6), xlabel="x (row/column of the Hessian)")
        ax.set_xticklabels(labels, fontsize=8)
        ax.set_yticklabels(labels, fontsize=8)
    return fig
