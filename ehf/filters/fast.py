"""The compiled engine: the record loop of any declared model, compiled with numba.

Each step evaluates the model's generated code (:mod:`ehf.models.declare`; CBERS-2's
variants are declared too, :func:`ehf.models.cbers2.derivation.declaration`) and runs Eqs.
10-15 in their compiled form, :func:`ehf.core.recursion.step_into`: the twins that stand
beside each numpy statement in :mod:`ehf.core.recursion`, written as loops into buffers made
once per record, which :mod:`ehf.core.kernel` hands to numba. The loop is compiled once per
model (per CBERS-2 variant), at the model's own sizes (:func:`compiled_loop`); the loop,
its binding to a model and the choice of a cache directory are this module's own.
``tests/test_twins.py`` holds the twins equal to their statements function by function,
``tests/test_kernel.py`` step by step, and ``tests/test_fast.py`` whole runs equal to the
reference engine.

Importing this module imports numba; ``engine="numpy"`` never imports it.

Compiled code is cached on disk in a directory keyed by the sources it is compiled from
(so an edit of :mod:`ehf.core.recursion` can never run stale code), under ``$EHF_CACHE_DIR``,
``$NUMBA_CACHE_DIR`` or the user's cache directory (``~/.cache/ehf``), whichever is
writable first. Where none is, the kernels compile in every process, with a notice.
The directories of other sources left beside it are removed once unused for
:data:`STALE_DAYS` days (:func:`prune_stale`).
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import inspect
import os
import re
import sys
import textwrap
import threading
import time
from collections import namedtuple
from pathlib import Path

import numpy as np
import numba

from ehf.core import cache, kernel, loop, recursion  # kernel: hands recursion's twins to numba
from ehf.core.loop import rebind
from ehf.core.recursion import OK, RunResult

#: Steps per compiled call (:data:`ehf.core.loop.CHUNK`).
CHUNK = loop.CHUNK


# ---------------------------------------------------------------- where the cache lives

def _source_digest():
    """Hash of everything the kernels are compiled from, and of numba's version."""
    h = hashlib.sha256(numba.__version__.encode())
    for module in (recursion, kernel):
        h.update(Path(module.__file__).read_bytes())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:16]


def cache_dir():
    """The directory numba's cache of these kernels goes to (:mod:`ehf.core.cache`), or None
    where none is writable."""
    return cache.directory(f"numba-{_source_digest()}")


def loop_cache(name, modules):
    """The directory :func:`cached_njit` keeps a loop's compiled code in (None without a
    writable :data:`CACHE_DIR`): beside it, named by ``name`` and a digest of ``modules``."""
    if CACHE_DIR is None:
        return None
    h = hashlib.sha256(CACHE_DIR.name.encode())
    for module in modules:
        h.update(Path(module.__file__).read_bytes())
    return CACHE_DIR.parent / f"{name}-{h.hexdigest()[:16]}"


def cached_njit(loop, name, modules, **options):
    """``numba.njit(loop)`` with numba's on-disk cache in a directory of its own beside
    :data:`CACHE_DIR`, keyed by the sources of ``modules`` (the module of ``loop`` and those
    whose jitable functions it calls), so that an edit to any of them compiles anew;
    ``options`` are numba's (``_nrt=False`` for a loop that allocates nothing).

    The loops of :mod:`ehf.filters.mekf` and :mod:`ehf.filters.ukf` are compiled so; without a writable
    cache directory (:data:`CACHE_DIR` None) the loop is compiled uncached.
    """
    cache = loop_cache(name, modules)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        _mark_used(cache)
    saved = numba.config.CACHE_DIR
    if cache is not None:
        numba.config.CACHE_DIR = str(cache)
    try:
        return numba.njit(**{"cache": cache is not None, "nogil": True, **options})(loop)
    finally:
        numba.config.CACHE_DIR = saved


#: Days the compiled code of other sources (another version of ehf, or an edit) may go
#: unused beside :data:`CACHE_DIR` before :func:`prune_stale` removes it.
STALE_DAYS = 30
#: The names this module gives its cache directories: ``numba-<digest>`` and
#: ``<loop>-<digest>`` (:func:`cached_njit`).
_CACHE_NAME = re.compile(r"[a-z_]+-[0-9a-f]{16}")


def _mark_used(path):
    """Set a cache directory's time to now: :func:`prune_stale` reads it as its last use."""
    try:
        os.utime(path)
    except OSError:
        pass


def prune_stale(base, keep=(), days=STALE_DAYS):
    """Remove from ``base`` the cache directories unused for ``days`` days, except ``keep``.

    Every edit or version of ehf compiles into a directory of its own (its name holds a
    digest of the sources), so without this they pile up, several MB each. Only
    directories named as this module names them, holding nothing but numba's cache files
    (``.nbi``, ``.nbc``), are removed; the directories in use are marked as used each time
    ehf is imported (:func:`_mark_used`), so one that another install still uses stays.
    Errors are ignored: a cache that cannot be cleaned is only larger. Returns the paths
    removed.
    """
    from ehf.data.files import remove_folders

    cutoff = time.time() - days * 86400.0
    keep = {Path(k).resolve() for k in keep}

    def stale(entry):
        return (bool(_CACHE_NAME.fullmatch(entry.name)) and entry.resolve() not in keep
                and entry.stat().st_mtime <= cutoff
                and all(f.is_dir() or f.suffix in (".nbi", ".nbc") for f in entry.rglob("*")))

    return remove_folders(base, stale)


def compiled_before(model=None):
    """Whether the record loop's compiled code for ``model`` (default CBERS-2's default
    variant) is already in the cache (no compile wait, :func:`compiled_loop`)."""
    if CACHE_DIR is None:
        return False
    if model is None:
        from ehf.models import cbers2
        model = cbers2.model()
    where = loop_cache("model", _bound_modules(model))
    return where.is_dir() and any(where.rglob("*.nbi"))


def _bound_modules(model):
    """The sources a model's compiled loop is keyed by (:func:`_bind`)."""
    return (recursion, kernel, sys.modules[__name__], model.generated)


#: About how long the first compile of the EKF / EHF / SOEHF loop of one model takes, in s,
#: as the notices say (the first compare --no-figures on an empty cache: 18.7-20.5 s measured
#: on the 2-core machine on 2026-12-18, numba 0.68, with another job running; a warm one
#: 2.2-2.3 s).
COMPILE_SECONDS = 20

CACHE_DIR = cache_dir()
if CACHE_DIR is not None:
    _mark_used(CACHE_DIR)
    prune_stale(CACHE_DIR.parent, keep=[CACHE_DIR])
if CACHE_DIR is None:
    print("ehf: note: no writable cache directory (set EHF_CACHE_DIR); the compiled filters "
          f"compile in every process (about {COMPILE_SECONDS} s)", file=sys.stderr)


# ---------------------------------------------------------------- the compiled pieces
# The functions of ehf.core.recursion that compiled code calls are registered by ehf.core.kernel.
# The loop below is a template: compiled_loop binds it to one model's generated functions
# and to ehf.core.recursion at the model's sizes. It calls them as globals rather than
# taking functions as arguments, which would defeat numba's on-disk cache. They are
# compiled without reference counting, like the step (ehf.core.kernel.JITABLE), and return
# nothing, so that code compiled either way may call them.


def _model(p, second, ws, u, dt, s):
    """Evaluate the model's f, F, h, H (and their Hessians when ``second``) at ``ws.x`` into
    the workspace ``ws`` (:func:`ehf.core.recursion.workspace`: the fields of
    :class:`ehf.core.recursion.ModelAt`), with the constants ``p``.

    The generated functions (``_f`` ... ``_hH``, bound by :func:`compiled_loop`) write
    every structurally non-zero entry, with no branches, so the matrices are zeroed once,
    when the workspace is made, not at every step."""
    x = ws.x
    _f(x, u, dt, p, ws.fx)           # noqa: F821 -- bound by compiled_loop
    _F(x, u, dt, p, ws.F)            # noqa: F821
    _h(x, s, p, ws.hx)               # noqa: F821
    _H(x, s, p, ws.H)                # noqa: F821
    if second:
        _fH(x, u, dt, p, ws.fH)      # noqa: F821
        _hH(x, s, p, ws.hH)          # noqa: F821


#: A record's per-step inputs as the compiled loops take them: measurements (N, 4), gyro
#: (N, 3), sun vector (N, 3), sub-step interval (N,), and the step plan of
#: :func:`ehf.core.recursion.step_plan` (Q scale, sub-steps, gap weight; each (N,)).
Inputs = namedtuple("Inputs", "Y U S DT QS NSUB GQ")
#: A filter's weights: Q and R, the gap's rate weight ``Q_gap`` and Eq. 15's ``S_bar``.
Weights = namedtuple("Weights", "Q Q_gap R S_bar")
#: The arrays of a :class:`~ehf.core.recursion.RunResult`, as the compiled loop writes them.
Outputs = namedtuple("Outputs", [f.name for f in dataclasses.fields(RunResult)])


# The loop's helpers are inlined into it (jitable), not compiled on their own: a loop
# compiled for a declared model (compiled_loop) passes them the buffers of its own sized
# copy of ehf.core.recursion, and a cached dispatcher's index would then name that copy's
# types, which a later process cannot unpickle before it has made the copy.
@kernel.jitable
def advance(ws, second):
    """Take the next state from the step's buffers (loops: cheaper than slices); Pbar and
    lam change only where ``second``."""
    n = ws.x.shape[0]
    for a in range(n):
        ws.x[a] = ws.x_next[a]
        for b in range(n):
            ws.P[a, b] = ws.P_next[a, b]
    if second:
        for a in range(n):
            ws.lam[a] = ws.lam_next[a]
            for b in range(n):
                ws.Pbar[a, b] = ws.Pbar_next[a, b]


def _record_loop(p, inp, WS, CFG, nothing, k0, out, info):
    """One chunk of a record: the model (constants ``p``), then
    :func:`ehf.core.recursion.step_into`, at every step (the template :func:`compiled_loop`
    compiles for a model).

    Step j propagates in ``inp.NSUB[j]`` sub-steps of ``inp.DT[j]`` (the first with the
    measurement, the others with ``nothing``, NaN), each with the weight of
    :func:`ehf.core.recursion.substep_Q`. ``WS`` is the run's
    :func:`ehf.core.recursion.workspace`, which holds the state (advanced in place), the
    weights and the gate's memory (:func:`ehf.core.recursion.recover_from_lockout`);
    ``CFG`` is :attr:`ehf.core.recursion.Parameters.config`. The steps are written to
    ``out`` (:data:`Outputs`). A failure stops the loop with ``info = (status, step,
    detail, min_eig, gamma_max)``. Compiled without reference counting (it allocates
    nothing; :data:`ehf.core.kernel.JITABLE`).
    """
    n, m = N_X, N_Y                  # noqa: F821 -- the model's sizes, bound by compiled_loop
    ws = WS[0]
    cfg = CFG[0]
    second = cfg.second
    qs, gq, sub = np.nan, np.nan, -1     # the sub-step whose weight ws.Qj holds
    for j in range(inp.Y.shape[0]):
        for i in range(inp.NSUB[j]):
            if inp.QS[j] != qs or inp.GQ[j] != gq or i != sub:
                recursion.substep_Q(ws.Qj, inp.QS[j], ws.Q, i, inp.GQ[j], ws.Q_gap)
                qs, gq, sub = inp.QS[j], inp.GQ[j], i
            y = inp.Y[j] if i == 0 else nothing
            _model(p, second, ws, inp.U[j], inp.DT[j], inp.S[j])
            status, detail, min_eig, gamma_max, g, feasible = recursion.step_into(ws, y, cfg)
            if status != OK:
                info[0], info[1], info[2], info[3], info[4] = (status, k0 + j, detail, min_eig,
                                                              gamma_max)
                return
            if i == 0:
                for a in range(n):
                    out.x_prior[j, a] = ws.x[a]
                    out.x[j, a] = ws.x_post[a]
                    out.P_diag[j, a] = ws.PM_inv[a, a]
                out.eq15_min_eig[j], out.gamma_max[j] = min_eig, gamma_max
                out.gamma_used[j], out.feasible[j] = g, feasible
                for a in range(m):
                    out.innovation[j, a] = ws.y_full[a]
                    out.rejected[j, a] = ws.rejected[a] != 0
            advance(ws, second)
            if i == 0:
                out.widened[j] = _lockout(ws.P, ws.memory, y, ws.rejected)  # noqa: F821
    info[0], info[1] = OK, k0 + inp.Y.shape[0]


_LOOPS = {}
_LOCK = threading.Lock()


def compiled_loop(model):
    """:func:`_record_loop` compiled for a model (:mod:`ehf.models.declare`, or a CBERS-2
    variant): its sizes (the twins of :func:`ehf.core.kernel.sized`) and its generated
    functions, so that a run compiles only the model and variant it uses.

    The loop's own code is reused with other globals, so nothing of it is copied, and it is
    cached on disk in a directory of its own, keyed by the sources and the model's digest
    (:func:`cached_njit`): a model compiles once per machine, not once per process (a
    closure over compiled functions would compile in every process).
    """
    g = model.generated
    with _LOCK:                     # compare's filters start in threads of their own
        if g.DIGEST not in _LOOPS:
            _LOOPS[g.DIGEST] = _bind(model)
    return _LOOPS[g.DIGEST]


def _bind(model):
    """The cached dispatcher of :func:`_record_loop` bound to ``model`` (:func:`compiled_loop`)."""
    g = model.generated
    rec = kernel.sized(model.n, model.m)
    fns = {"_f": g.f, "_F": g.F, "_fH": g.f_hessians, "_h": g.h, "_H": g.H, "_hH": g.h_hessians}
    for fn in fns.values():
        kernel.jitable(fn)
    tag = g.DIGEST
    evaluate = kernel.jitable(rebind(_model, fns, tag))
    # the gate's lock-out rule as it stands, compiled like the step (it allocates nothing)
    lockout = kernel.jitable(rebind(recursion.recover_from_lockout, {}, tag))
    body = rebind(_record_loop, {"_model": evaluate, "recursion": rec, "N_X": model.n,
                                  "N_Y": model.m, "_lockout": lockout}, tag)
    return cached_njit(body, "model", _bound_modules(model), **kernel.JITABLE)


def _compiled_for(model):
    """``(loop, sizes)`` of a model: its compiled loop and ``(n, m, inputs, signals)``."""
    if getattr(model, "generated", None) is None:
        raise ValueError(f"the compiled engine runs models with generated code (CBERS-2 and "
                         f"declared models, ehf.models.declare), not {type(model).__name__}; "
                         "use engine='numpy' (ehf.filters) for other models")
    return compiled_loop(model), (model.n, model.m, len(model.inputs), len(model.signals))


def weights(parameters, Q_gap):
    """The :data:`Weights` of ``parameters`` (contiguous, as the compiled loops read them)."""
    p = parameters
    return Weights(np.ascontiguousarray(p.Q), np.ascontiguousarray(Q_gap),
                   np.ascontiguousarray(p.R), np.ascontiguousarray(p.S_bar))


def run(model, parameters, state, Y, U, S, DT, q_scale=None, substeps=None, gap_q=None,
        Q_gap=None, progress=None):
    """Run a filter on a record's arrays, compiled.

    Parameters
    ----------
    model : ehf.models.declare.Model or ehf.models.cbers2.Cbers2Model
        Any model with generated code (a declared model, or a CBERS-2 variant), whose loop
        is compiled for its own sizes on first use (:func:`compiled_loop`).
    parameters : ehf.core.recursion.Parameters
        The filter (its rung and every parameter), validated.
    state : ehf.core.recursion.State
        The initial state.
    Y, U, S, DT : array_like
        Measurements (N, m) with NaN where missing, inputs (N, .) (CBERS-2: the gyro in
        deg/s), signals (N, .) (CBERS-2: the sun vector) and the propagation interval of
        each sub-step (N,) in s.
    q_scale : array_like, (N,), optional
        Step k uses ``q_scale[k] * Q`` (default 1): Q for that step's interval.
    substeps : array_like of int, (N,), optional
        Step k propagates in ``substeps[k]`` sub-steps of ``DT[k]`` (default 1), the
        first with the measurement, the others without: how a gap is bridged.
    gap_q, Q_gap : array_like, optional
        Across a bridged gap, sub-step i adds ``(2i + 1) gap_q[k] Q_gap`` to Q, so that
        over the gap it adds ``(substeps[k] sqrt(gap_q[k]))^2 Q_gap``: the error of an
        unknown constant rate of variance ``Q_gap`` held for the gap's length
        (``gap_q[k] = DT[k]^2`` there, 0 elsewhere; default none).
    progress : callable, optional
        Called as ``progress(k, N)`` before each chunk of :data:`CHUNK` steps and at the end.

    Returns
    -------
    result : ehf.core.recursion.RunResult
    final : ehf.core.recursion.State
        The state after the last step.

    Raises
    ------
    FilterError
        Eq. 15 failed under ``infeasible="raise"``, or the filter diverged; the same
        message as the reference engine.
    """
    record_loop, (n, m, n_u, n_s) = _compiled_for(model)
    parameters.check_model(n, m)
    state.check(parameters)
    Y, U, S, DT = (np.ascontiguousarray(a, dtype=float) for a in (Y, U, S, DT))
    N = Y.shape[0]
    U, S = U.reshape(N, n_u) if U.size == 0 else U, S.reshape(N, n_s) if S.size == 0 else S
    QS, NSUB, GQ, Q_gap = recursion.step_plan(q_scale, substeps, N, gap_q, Q_gap, n)
    for name, a, shape in (("Y", Y, (N, m)), ("U", U, (N, n_u)), ("S", S, (N, n_s)),
                           ("DT", DT, (N,))):
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    out = RunResult.empty(N, n, m)
    p = parameters
    ws = recursion.workspace(n, m, *hessian_entries(model))
    recursion.load(ws, state.x, state.P, state.Pbar, state.lam, Q=p.Q, R=p.R, S_bar=p.S_bar,
                   Q_gap=Q_gap)
    nothing = np.full(m, np.nan)
    info = np.zeros(5)

    for sl in loop.chunks(N, progress, NSUB):
        record_loop(model.p, Inputs(Y[sl], U[sl], S[sl], DT[sl], QS[sl], NSUB[sl], GQ[sl]), ws,
                    p.config, nothing, state.k + sl.start,
                    Outputs(*(getattr(out, f)[sl] for f in Outputs._fields)), info)
        if int(info[0]) != OK:
            k = int(info[1])
            loop.raise_with_partial(lambda: recursion.raise_failure(
                int(info[0]), k, int(info[2]), info[3], p.gamma, info[4]), out, k - state.k)
    w = ws[0]
    return out, recursion.State(x=w["x"].copy(), P=w["P"].copy(), Pbar=w["Pbar"].copy(),
                                lam=w["lam"].copy(), k=state.k + N)


_ENTRIES = {}


def hessian_entries(model):
    """The structural non-zeros ``(i, j, k)`` of the model's Hessians of f and h, as its
    generated code writes them (:func:`written_entries`): the entries
    the compiled step's second-order terms sum over."""
    g = model.generated
    if g.DIGEST not in _ENTRIES:
        _ENTRIES[g.DIGEST] = (written_entries(g.f_hessians),
                              written_entries(g.h_hessians))
    return _ENTRIES[g.DIGEST]


def _residual_loop(p, X, Y, U, S, DT, out_w, out_v, fv, hv):
    """``w_k = x_k+1 - f(x_k, u_k)`` and ``v_k = y_k - h(x_k)`` along the states X
    (``fv``, ``hv``: scratch of n and m); the template :func:`residual_loop` compiles."""
    for j in range(X.shape[0]):
        _f(X[j], U[j], DT[j], p, fv)    # noqa: F821 -- bound by residual_loop
        _h(X[j], S[j], p, hv)           # noqa: F821
        last = j + 1 == X.shape[0]      # w_N-1 reaches no estimation error
        for a in range(X.shape[1]):     # loops: an array expression allocates at every step
            out_w[j, a] = 0.0 if last else X[j + 1, a] - fv[a]
        for a in range(Y.shape[1]):
            out_v[j, a] = Y[j, a] - hv[a]


_RESIDUALS = {}


def residual_loop(model):
    """:func:`_residual_loop` compiled for ``model`` (its generated f and h), cached on disk."""
    g = model.generated
    with _LOCK:
        if g.DIGEST not in _RESIDUALS:
            for fn in (g.f, g.h):
                kernel.jitable(fn)
            _RESIDUALS[g.DIGEST] = cached_njit(rebind(_residual_loop, {"_f": g.f, "_h": g.h}, g.DIGEST),
                                               "residuals", (sys.modules[__name__], g))
    return _RESIDUALS[g.DIGEST]


def disturbances(model, truth, Y, U, S, DT):
    """The disturbances a record's truth implies under the model: ``(w, v)``, each (N, .).

    ``w_k = x_k+1 - f(x_k, u_k)`` (0 for the last step) and ``v_k = y_k - h(x_k)`` (NaN
    where y is missing): the process and measurement disturbances of Eq. 6, model error
    included, as :func:`ehf.studies.guarantee.disturbances` computes them in Python.
    """
    X, Y, U, S, DT = (np.ascontiguousarray(a, dtype=float) for a in (truth, Y, U, S, DT))
    w, v = np.empty_like(X), np.empty_like(Y)
    residual_loop(model)(model.p, X, Y, U, S, DT, w, v, np.empty(X.shape[1]),
                         np.empty(Y.shape[1]))
    return w, v


def written_entries(fn):
    """The indices a generated function (:func:`ehf.models.codegen.function_source`) writes
    into ``out``, sorted: the structural non-zeros of its result, every other entry being
    zero wherever it is evaluated. Read from its source, so nothing is evaluated (and
    sympy, which the code generator needs, is never imported at run time).

    The compiled engine sums the second-order terms of Eq. 11 over these entries of the
    Hessians only (:func:`ehf.core.recursion.trace_terms_into`).
    """
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Assign):
            continue
        for target in node.targets:
            if (isinstance(target, ast.Subscript) and isinstance(target.value, ast.Name)
                    and target.value.id == "out"):
                index = target.slice
                items = index.elts if isinstance(index, ast.Tuple) else [index]
                out.append(tuple(ast.literal_eval(i) for i in items))
    return sorted(out)
