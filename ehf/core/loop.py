"""The record loop around every filter's step: sub-steps across gaps, progress, chunks and
the partial result of a run that stops.

Each engine steps a record the same way: step k takes the measurement ``y_k`` and
propagates over ``substeps[k]`` sub-steps (the others without a measurement; how a gap is
bridged, :func:`ehf.core.recursion.step_plan`), and a run that stops raises a
:class:`~ehf.core.recursion.FilterError` carrying what it recorded before the failing step.
:func:`drive` is that loop for the engines driven from Python (the reference EKF / EHF /
SOEHF of :mod:`ehf.filters`, and the UKF and MEKF on the numpy engine); the compiled
engines run their loop in chunks of :data:`CHUNK` steps from :func:`chunks` and attach
the partial result with :func:`raise_with_partial`.

Nothing here imports numba.
"""

from __future__ import annotations

from ehf.core.recursion import FilterError

#: Steps per compiled call: bounds the time between progress reports.
CHUNK = 4096


def drive(N, substeps, out, first, rest, progress=None):
    """Step a record from Python.

    Parameters
    ----------
    N : int
        Steps.
    substeps : ndarray of int, (N,)
        Sub-steps of each step (:func:`ehf.core.recursion.step_plan`).
    out : ehf.core.recursion.RunResult
        What the run records; ``first`` fills row k.
    first : callable
        ``first(k)``: step k with its measurement (recording row k of ``out``).
    rest : callable
        ``rest(k, i)``: sub-step ``i = 1 .. substeps[k] - 1`` of step k, without one.
    progress : callable, optional
        ``progress(k, N)`` about every 2 % of the record and at the end.

    Raises
    ------
    FilterError
        From a step, with ``partial = out.head(k)``: the steps before the failing one.
    """
    every = max(1, N // 50)
    for k in range(N):
        if progress is not None and k % every == 0:
            progress(k, N)
        try:
            first(k)
            for i in range(1, substeps[k]):
                rest(k, i)
        except FilterError as exc:
            exc.partial = out.head(k)
            raise
    if progress is not None:
        progress(N, N)


def chunks(N, progress=None):
    """Consecutive slices of at most :data:`CHUNK` of ``N`` steps, with ``progress(k, N)``
    before each and at the end: how the compiled loops of :mod:`ehf.filters.fast`,
    :mod:`ehf.filters.ukf` and :mod:`ehf.filters.mekf` are driven (a generator, so that the
    compiled loop is called straight from the engine's ``run``)."""
    for start in range(0, N, CHUNK):
        if progress is not None:
            progress(start, N)
        yield slice(start, min(N, start + CHUNK))
    if progress is not None:
        progress(N, N)


def raise_with_partial(fail, out, done):
    """Call ``fail()``, which raises a :class:`~ehf.core.recursion.FilterError`, and attach to it
    what the run recorded before it stopped: ``out.head(done)``."""
    try:
        fail()
    except FilterError as exc:
        exc.partial = out.head(done)
        raise
