"""The record loop around every filter's step: sub-steps across gaps, progress, chunks and
the partial result of a run that stops.

Each engine steps a record the same way: step k takes the measurement ``y_k`` and
propagates over ``substeps[k]`` sub-steps (the others without a measurement; how a gap is
bridged, :func:`ehf.core.recursion.step_plan`), and a run that stops raises a
:class:`~ehf.core.recursion.FilterError` carrying what it recorded before the failing step.
:func:`drive` is that loop for the engines driven from Python (the reference EKF / EHF /
SOEHF of :mod:`ehf.filters`, and the UKF and MEKF on the numpy engine); the compiled
engines run their loop in chunks of :data:`CHUNK` steps from :func:`chunks` and attach
the partial result with :func:`raise_with_partial`. :func:`rebind` gives a loop's code
(or a step's) other callees: how the engines bind one template to each model's generated
functions.

Nothing here imports numba.
"""

from __future__ import annotations

import types

import numpy as np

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


def chunks(N, progress=None, substeps=None):
    """Consecutive slices of the ``N`` steps, each of at most :data:`CHUNK` sub-steps
    (``substeps``, default one per step; a single step may exceed it), with
    ``progress(k, N)`` before each and at the end: how the compiled loops of
    :mod:`ehf.filters.fast`, :mod:`ehf.filters.ukf` and :mod:`ehf.filters.mekf` are driven
    (a generator, so that the compiled loop is called straight from the engine's ``run``).

    Counting sub-steps, not steps, bounds the time between two calls of ``progress``
    across bridged gaps too: a caller that stops a run from ``progress`` (by raising in it,
    as :func:`ehf.runs.pipeline.compare` does on Ctrl-C) is heard within one chunk.
    """
    # done[k]: the sub-steps of steps 0 .. k-1
    done = np.arange(N + 1, dtype=np.int64) if substeps is None else \
        np.concatenate(([0], np.cumsum(substeps, dtype=np.int64)))
    start = 0
    while start < N:
        if progress is not None:
            progress(start, N)
        end = int(np.searchsorted(done, done[start] + CHUNK, side="right")) - 1
        end = min(N, max(end, start + 1))
        yield slice(start, end)
        start = end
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


def rebind(fn, names, tag):
    """``fn`` with its globals extended by ``names``: the same code, other callees, named
    ``<name>_<tag>``.

    The name must differ per binding (``tag``: the model's digest). numba names the machine
    code of a function by its qualified name and a counter that restarts in every process,
    so two bindings of one function compiled in different processes and loaded from the
    on-disk cache into a third would share a symbol, and one model's loop would call the
    other's functions.
    """
    fn = getattr(fn, "py_func", fn)
    bound = types.FunctionType(fn.__code__, {**fn.__globals__, **names}, f"{fn.__name__}_{tag}",
                               fn.__defaults__, fn.__closure__)
    bound.__qualname__ = f"{fn.__qualname__}_{tag}"
    return bound
