"""Bring your own model: a system declared once in sympy becomes a model every filter runs.

A declaration names the state, the inputs the dynamics take (e.g. gyro rates), the known
signals the measurements take (e.g. a reference vector), the constants, the dynamics
(continuous, discretised by one explicit Euler step over ``dt``, or discrete) and each
measurement with its unit, noise and plausible range. From it the package derives
``F = df/dx``, ``H = dh/dx`` and the Hessians ``d2f_i/dx2``, ``d2h_i/dx2`` with sympy,
writes them as plain Python (:mod:`ehf.models.codegen`) into a module in the user's cache
directory (:mod:`ehf.core.cache`), keyed by a digest of the declaration, and imports it: a
declaration seen before is not derived again, one that changed is regenerated. The
compiled engine compiles its record loop for the model's own sizes
(:func:`ehf.filters.fast.run`).

Conventions of the model functions, as for :class:`ehf.models.cbers2.Cbers2Model`:
``f(x, u, dt)``, ``F(x, u, dt)``, ``f_hessians(x, u, dt)``; ``h(x, s)``, ``H(x, s)``,
``h_hessians(x, s)``; 1-D arrays in, new arrays out, Hessians stacked along the first axis.
The dynamics see the state, the inputs, the constants and ``dt``; the measurements see the
state, the signals and the constants.

A first model
-------------
A pendulum observed through the sine of its angle, in seven lines:

>>> import sympy as sp
>>> from ehf.models import declare
>>> a, w = sp.symbols("a w", real=True)
>>> pendulum = declare.model(
...     "pendulum",
...     states=[declare.State(a, "rad", sigma0=0.3, walk=1e-3),
...             declare.State(w, "rad/s", sigma0=0.3, walk=1e-2)],
...     rate=[w, -9.81 * sp.sin(a)],
...     measurements=[declare.Measurement("bob_x", sp.sin(a), "1", sigma=0.02,
...                                       range=(-1.1, 1.1))])
>>> pendulum.n, pendulum.m, pendulum.linear
(2, 1, False)
>>> pendulum.H([0.0, 0.0], []).tolist()
[[1.0, 0.0]]
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import keyword
import math
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy as sp

from ehf.core import cache
from ehf.models import codegen

#: The sampling interval, s: the symbol a discrete map (``step=``) may use; a continuous
#: ``rate=`` is discretised as ``x + dt * rate``.
dt = sp.Symbol("dt", positive=True)

#: The record columns that are not the model's: a declared name may not be one of them.
RESERVED = ("t", "filter")
#: The generated code's own names (its arguments, its module, the common subexpressions
#: ``c0, c1, ...``): a symbol may not be called so.
CODE_NAMES = ("x", "u", "s", "p", "out", "dt", "math")
#: What makes an expression not twice differentiable everywhere: its Hessian would hold
#: a delta or a jump that the generated code cannot evaluate.
NOT_SMOOTH = (sp.Abs, sp.sign, sp.Heaviside, sp.DiracDelta, sp.Piecewise, sp.Min, sp.Max,
              sp.floor, sp.ceiling, sp.Mod, sp.Derivative, sp.Subs)


class DeclarationError(ValueError):
    """A declaration that cannot become a model; the message names the model and the cause."""


@dataclass(frozen=True)
class State:
    """One state component: its symbol, unit, initial 1-sigma ``sigma0`` (the default P0)
    and random-walk density ``walk`` in unit/sqrt(s) (the default Q is ``walk**2 dt``).
    ``label``: how figures write it (default its name); ``x0``: the default initial
    estimate (where the model has no ``initial`` rule, :func:`model`)."""

    symbol: sp.Symbol
    unit: str
    sigma0: float = 1.0
    walk: float = 0.0
    label: str | None = None
    x0: float = 0.0


@dataclass(frozen=True)
class Input:
    """A per-step input of the dynamics (a record column), e.g. a gyro rate; ``range``: the
    plausible values (lo, hi), outside which the loader refuses a record."""

    symbol: sp.Symbol
    unit: str
    range: tuple[float, float] | None = None


@dataclass(frozen=True)
class Signal:
    """A known per-step signal of the measurements (a record column), e.g. a reference
    vector; ``range`` as for :class:`Input`."""

    symbol: sp.Symbol
    unit: str
    range: tuple[float, float] | None = None


@dataclass(frozen=True)
class Constant:
    """A named constant of the model with its value and unit, e.g. an orbital rate."""

    symbol: sp.Symbol
    value: float
    unit: str


@dataclass(frozen=True)
class Measurement:
    """One measured component: its record column ``name``, expression in the state (and the
    signals and constants), unit, 1-sigma noise ``sigma`` (the default R) and plausible
    ``range`` (lo, hi). A measurement may be missing (empty) in any row."""

    name: str
    expr: sp.Expr
    unit: str
    sigma: float
    range: tuple[float, float]
    label: str | None = None


def _fail(name, cause):
    raise DeclarationError(f"model {name!r}: {cause}")


def _positive(value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(v) and v > 0


def _finite(value):
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def _range(name, what, r):
    if r is None:
        return None
    try:
        lo, hi = (float(v) for v in r)
    except (TypeError, ValueError):
        _fail(name, f"the range of {what} must be two numbers (lo, hi), got {r!r}")
    if not (lo < hi):
        _fail(name, f"the range of {what} must have lo < hi, got {r!r}")
    return lo, hi


def _spd(name, what, M, size, semidefinite=False):
    M = np.asarray(M, dtype=float)
    if M.shape != (size, size):
        _fail(name, f"{what} must be {size}x{size}, got shape {M.shape}")
    if not (np.all(np.isfinite(M)) and np.allclose(M, M.T)):
        _fail(name, f"{what} must be a finite symmetric matrix")
    if semidefinite:
        if np.linalg.eigvalsh(M).min() < -1e-12 * max(1.0, np.abs(M).max()):
            _fail(name, f"{what} is not positive semidefinite")
        return M
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        _fail(name, f"{what} is not positive definite")
    return M


def _smooth(name, what, expr):
    bad = [a for a in sp.preorder_traversal(expr) if isinstance(a, NOT_SMOOTH)]
    if bad:
        _fail(name, f"{what} is not twice differentiable: it contains {bad[0]}")
    if expr.has(sp.I, sp.zoo, sp.nan, sp.oo):
        _fail(name, f"{what} is not a finite real expression: {expr}")


@dataclass(frozen=True)
class Declaration:
    """A model as declared: what :func:`model` checks, derives and generates code from."""

    name: str
    states: tuple
    measurements: tuple
    f: sp.Matrix                      # the discrete map, in states, inputs, constants, dt
    inputs: tuple = ()
    signals: tuple = ()
    constants: tuple = ()
    P0: np.ndarray | None = None
    Q: np.ndarray | None = None       # per second: Q of a step is Q dt
    R: np.ndarray | None = None
    doc: str = ""
    initial: object = None            # initial(record) -> x0, or None
    attitude: object = None           # ehf.models.attitude.Attitude, or None

    @property
    def X(self):
        return sp.Matrix([s.symbol for s in self.states])

    @property
    def h(self):
        return sp.Matrix([m.expr for m in self.measurements])

    def digest(self):
        """A digest of everything the generated code depends on."""
        # The code generator's source, not this whole module's: an edit elsewhere in this
        # module leaves every generated model (CBERS-2's shipped ones too) as it is.
        parts = [self.name, sp.__version__, Path(codegen.__file__).read_text(),
                 inspect.getsource(expressions), inspect.getsource(generate_source)]
        for group in (self.states, self.inputs, self.signals, self.constants):
            parts += [sp.srepr(v.symbol) for v in group]
        parts += [sp.srepr(e) for e in self.f] + [sp.srepr(m.expr) for m in self.measurements]
        if self.attitude is not None:
            from ehf.models import attitude
            a = self.attitude
            parts += [Path(attitude.__file__).read_text()]
            parts += [sp.srepr(sp.sympify(e)) for e in (*a.angles, *a.biases, *a.rates,
                                                          *a.frame_rate, *(a.measurements or ()))]
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _check(d):
    """Every check of a declaration that needs no derivative (item by item, one line each)."""
    name = d.name
    if not (isinstance(name, str) and name.isidentifier() and not keyword.iskeyword(name)):
        raise DeclarationError(f"a model's name must be a Python identifier, got {name!r}")
    if not d.states:
        _fail(name, "declares no state")
    if not d.measurements:
        _fail(name, "declares no measurement")
    seen = {}
    for kind, group in (("state", d.states), ("input", d.inputs), ("signal", d.signals),
                        ("constant", d.constants)):
        for v in group:
            if not isinstance(v.symbol, sp.Symbol):
                _fail(name, f"a {kind} must be a sympy Symbol, got {v.symbol!r}")
            if not (isinstance(v.unit, str) and v.unit.strip()):
                _fail(name, f"the {kind} {v.symbol} has no unit (use '1' for a pure number)")
            seen.setdefault(str(v.symbol), []).append(kind)
    for m in d.measurements:
        if not (isinstance(m.unit, str) and m.unit.strip()):
            _fail(name, f"the measurement {m.name!r} has no unit (use '1' for a pure number)")
        seen.setdefault(m.name, []).append("measurement")
    for s in d.states:
        seen.setdefault(f"{s.symbol}_true", []).append("truth column")
    for n, kinds in seen.items():
        if not n.isidentifier() or keyword.iskeyword(n):
            _fail(name, f"{kinds[0]} name {n!r} is not a Python identifier")
        if len(kinds) > 1:
            _fail(name, f"the name {n!r} is used twice (as {' and '.join(kinds)}); "
                        "every record column needs its own")
        if n in RESERVED:
            _fail(name, f"the {kinds[0]} name {n!r} clashes with the record column {n!r}")
        if kinds[0] != "measurement" and kinds[0] != "truth column" and (
                n in CODE_NAMES or re.fullmatch(r"c\d+", n)):
            _fail(name, f"the {kinds[0]} name {n!r} is one the generated code uses itself; "
                        "rename the symbol")
    n_x = len(d.states)
    if d.f.shape != (n_x, 1):
        _fail(name, f"the dynamics have {d.f.rows} components for {n_x} states")
    for s in d.states:
        if not _positive(s.sigma0):
            _fail(name, f"the initial sigma of {s.symbol} must be positive, got {s.sigma0!r}")
        if not (_finite(s.walk) and float(s.walk) >= 0):
            _fail(name, f"the random walk of {s.symbol} must be a number >= 0, got {s.walk!r}")
        if not _finite(s.x0):
            _fail(name, f"the x0 of {s.symbol} must be a finite number, got {s.x0!r}")
    for c in d.constants:
        if not _finite(c.value):
            _fail(name, f"the constant {c.symbol} must be a finite number, got {c.value!r}")
    for m in d.measurements:
        if not _positive(m.sigma):
            _fail(name, f"the noise of {m.name!r} must be a positive 1-sigma, got {m.sigma!r}")
        if m.range is None:
            _fail(name, f"the measurement {m.name!r} needs a plausible range (lo, hi)")
        _range(name, f"measurement {m.name!r}", m.range)
    for v in d.inputs + d.signals:
        _range(name, str(v.symbol), v.range)
    known = {s.symbol for s in d.states} | {c.symbol for c in d.constants}
    f_known = known | {v.symbol for v in d.inputs} | {dt}
    h_known = known | {v.symbol for v in d.signals}
    signals = {v.symbol for v in d.signals}
    inputs = {v.symbol for v in d.inputs}
    for i, e in enumerate(d.f):
        e = sp.sympify(e)
        _smooth(name, f"the dynamics of {d.states[i].symbol}", e)
        for s in sorted(e.free_symbols - f_known, key=str):
            hint = (" (a signal: the dynamics take inputs only; declare it as an Input)"
                    if s in signals else " (declare it as a State, Input or Constant, with a unit)")
            _fail(name, f"the dynamics of {d.states[i].symbol} use the symbol {s}, which is "
                        f"declared nowhere{hint}")
    states = {s.symbol for s in d.states}
    for m in d.measurements:
        e = sp.sympify(m.expr)
        _smooth(name, f"the measurement {m.name!r}", e)
        for s in sorted(e.free_symbols - h_known, key=str):
            hint = (" (an input: measurements take signals only; declare it as a Signal)"
                    if s in inputs else " (declare it as a State, Signal or Constant, with a unit)")
            _fail(name, f"the measurement {m.name!r} uses the symbol {s}, which is declared "
                        f"nowhere{hint}")
        if not (e.free_symbols & states):
            _fail(name, f"the measurement {m.name!r} depends on no state: it carries no "
                        "information about the state")
    if d.attitude is not None:
        _check_attitude(d)


def _units(d, group, symbols, allowed, what):
    """The one unit of ``symbols`` (declared in ``group``), which must be one of ``allowed``."""
    unit = {str(v.symbol): v.unit for v in group}
    found = {unit.get(str(s)) for s in symbols}
    if len(found) != 1 or next(iter(found)) not in allowed:
        _fail(d.name, f"the attitude's {what} must share one unit of {', '.join(allowed)}; "
                      f"got {sorted(map(str, found))}")
    return found.pop()


def _check_attitude(d):
    """The checks of an :class:`ehf.models.attitude.Attitude` declaration."""
    from ehf.models import attitude as att_module
    name, att = d.name, d.attitude
    try:
        angles, biases, rates = (tuple(att.angles), tuple(att.biases), tuple(att.rates))
    except (AttributeError, TypeError):
        _fail(name, f"attitude must be an ehf.models.attitude.Attitude, got {att!r}")
    if len(angles) != 3 or len(biases) != 3 or len(rates) != 3:
        _fail(name, "the attitude needs three angles, three biases and three gyro rates")
    if [str(s) for s in angles + biases] != [str(s.symbol) for s in d.states]:
        _fail(name, "with an attitude the state must be its three angles then its three "
                    f"biases, in that order; the state is {[str(s.symbol) for s in d.states]}")
    if {str(s) for s in rates} - {str(v.symbol) for v in d.inputs}:
        _fail(name, "the attitude's gyro rates must be declared inputs")
    _units(d, d.states, angles, tuple(att_module.ANGLE_UNITS), "angles")
    _units(d, d.states, biases, tuple(att_module.RATE_UNITS), "biases")
    _units(d, d.inputs, rates, tuple(att_module.RATE_UNITS), "gyro rates")
    constants = {c.symbol for c in d.constants}
    if len(tuple(att.frame_rate)) != 3:
        _fail(name, "the attitude's frame_rate must have three components (rad/s)")
    for e in att.frame_rate:
        extra = sp.sympify(e).free_symbols - constants
        if extra:
            _fail(name, f"the attitude's frame_rate uses {sorted(map(str, extra))}, which are "
                        "not constants")
    taken = set(att_module.NAMES) | {"C", "eps"}
    for group in (d.states, d.inputs, d.signals, d.constants):
        for v in group:
            if str(v.symbol) in taken:
                _fail(name, f"the name {str(v.symbol)!r} is one the MEKF's generated code uses "
                            "itself; rename the symbol")
    if att.measurements is not None:
        if len(tuple(att.measurements)) != len(d.measurements):
            _fail(name, f"the attitude gives {len(tuple(att.measurements))} measurements "
                        f"for {len(d.measurements)} declared")
        known = set(att_module.C) | {v.symbol for v in d.signals} | constants
        for m, e in zip(d.measurements, att.measurements):
            e = sp.sympify(e)
            _smooth(name, f"the attitude measurement {m.name!r}", e)
            extra = e.free_symbols - known
            if extra:
                _fail(name, f"the attitude measurement {m.name!r} uses "
                            f"{sorted(map(str, extra))}: it may use the attitude matrix "
                            "ehf.models.attitude.C, the signals and the constants only")


# ------------------------------------------------------------------------ the generated code

def expressions(d):
    """The model's expressions: ``f`` (n x 1), ``F`` (n x n), ``f_hessians`` (n matrices
    n x n), ``h`` (m x 1), ``H`` (m x n), ``h_hessians`` (m matrices n x n)."""
    X = d.X
    f, h = d.f, d.h
    return {"f": f, "F": f.jacobian(X), "f_hessians": [sp.hessian(e, X) for e in f],
            "h": h, "H": h.jacobian(X), "h_hessians": [sp.hessian(e, X) for e in h]}


def generate_source(d):
    """The text of a declaration's generated module."""
    ex = expressions(d)
    names = lambda group: [str(v.symbol) for v in group]   # noqa: E731
    unpack_f = (codegen.unpack(names(d.states), "x") + codegen.unpack(names(d.inputs), "u")
                + codegen.unpack(names(d.constants), "p"))
    unpack_h = (codegen.unpack(names(d.states), "x") + codegen.unpack(names(d.signals), "s")
                + codegen.unpack(names(d.constants), "p"))
    linear = all(all(e == 0 for e in H) for H in ex["f_hessians"] + ex["h_hessians"])
    parts = [f'"""Generated by ehf.models.declare from the declaration of {d.name!r}. Do not edit.',
             "",
             "Each function writes the non-zero entries of its result into ``out``, which the",
             "caller allocates and zeroes, and returns nothing (so that compiled code of either",
             'kind may call it); ``p`` holds the constants in declared order."""',
             "", "import math", "", f"NAME = {d.name!r}", f"DIGEST = {d.digest()!r}",
             f"LINEAR = {linear}"]
    for key, what in (("f", "discrete map f"), ("F", "Jacobian F = df/dx"),
                      ("f_hessians", "Hessians d2f_i/dx2")):
        parts += ["", "", codegen.function_source(key, ["x", "u", "dt", "p"], unpack_f,
                                                  codegen.entries(ex[key]), f"The {what}.",
                                                  returns=False)]
    for key, what in (("h", "measurement h"), ("H", "Jacobian H = dh/dx"),
                      ("h_hessians", "Hessians d2h_i/dx2")):
        parts += ["", "", codegen.function_source(key, ["x", "s", "p"], unpack_h,
                                                  codegen.entries(ex[key]), f"The {what}.",
                                                  returns=False)]
    parts += ["", "", "#: Whether the model declares an attitude, so that the MEKF runs it.",
              f"ATTITUDE = {d.attitude is not None}"]
    if d.attitude is not None:
        parts += _attitude_sources(d)
    return "\n".join(parts) + "\n"


def _attitude_sources(d):
    """The MEKF's functions of a declaration with an attitude (:mod:`ehf.models.attitude`)."""
    from ehf.models import attitude
    a = d.attitude
    unit = {str(v.symbol): v.unit for v in (*d.states, *d.inputs)}
    ex = attitude.expressions(a, unit[str(a.angles[0])], unit[str(a.biases[0])],
                              unit[str(a.rates[0])], d.h, dt)
    names = lambda group: [str(v.symbol) for v in group]   # noqa: E731
    return attitude.sources(ex, [str(b) for b in a.biases], names(d.inputs), names(d.signals),
                            names(d.constants), unit[str(a.angles[0])])


def _module_dir():
    found = cache.directory("models")
    if found is None:             # nowhere to keep it: this process's own folder
        found = Path(tempfile.mkdtemp(prefix="ehf-models-"))
    return found


def _import(path, module_name):
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def generated_module(d):
    """Import the declaration's generated module, generating it first where the cache has
    none for this digest. Returns ``(module, path)``."""
    digest = d.digest()
    module_name = f"ehf_generated_{d.name}_{digest}"
    if module_name in sys.modules:
        mod = sys.modules[module_name]
        return mod, Path(mod.__file__)
    path = _module_dir() / f"{d.name}-{digest}.py"
    if not path.is_file():
        ex = expressions(d)
        for key in ("F", "H"):                # derivatives that sympy could not take
            for e in ex[key]:
                _smooth(d.name, f"the derivative {key}", e)
        text = generate_source(d)
        tmp = path.with_name(f".{path.name}.tmp-{digest}-{id(d)}")
        tmp.write_text(text)
        tmp.replace(path)                     # whole or absent
    return _import(path, module_name), path


# ------------------------------------------------------------------------ the model

def _vector(v, n, what):
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class Model:
    """A declared model, generated and ready for every filter (make one with :func:`model`).

    Attributes
    ----------
    name : str
    declaration : Declaration
    n, m : int
        States and measurements.
    linear : bool
        True where every Hessian is zero: the H-infinity promise of Eq. 6 is then a theorem
        (:func:`ehf.runs.scoring.bound_applies`).
    p : ndarray
        The constants' values, in declared order.
    source : pathlib.Path
        The generated module's file.
    """

    name: str
    declaration: Declaration
    generated: object = field(repr=False)
    source: Path = field(repr=False)

    @property
    def n(self):
        return len(self.declaration.states)

    @property
    def m(self):
        return len(self.declaration.measurements)

    @property
    def linear(self):
        return bool(self.generated.LINEAR)

    @property
    def attitude(self):
        """True where the model declares an attitude (:class:`ehf.models.attitude.Attitude`):
        the MEKF runs it."""
        return bool(getattr(self.generated, "ATTITUDE", False))

    @property
    def p(self):
        return np.array([float(c.value) for c in self.declaration.constants], dtype=float)

    @property
    def state(self):
        """State names."""
        return tuple(str(s.symbol) for s in self.declaration.states)

    @property
    def state_units(self):
        return tuple(s.unit for s in self.declaration.states)

    @property
    def inputs(self):
        """Input column names."""
        return tuple(str(v.symbol) for v in self.declaration.inputs)

    @property
    def signals(self):
        """Signal column names."""
        return tuple(str(v.symbol) for v in self.declaration.signals)

    @property
    def measurements(self):
        """Measurement column names."""
        return tuple(m.name for m in self.declaration.measurements)

    @property
    def measurement_units(self):
        return tuple(m.unit for m in self.declaration.measurements)

    @property
    def labels(self):
        """How figures write the state components."""
        return tuple(s.label or str(s.symbol) for s in self.declaration.states)

    @property
    def x0(self):
        """The declared default initial estimate."""
        return tuple(float(s.x0) for s in self.declaration.states)

    def initial_estimate(self, record):
        """The initial estimate for a record (a validated frame): the declaration's
        ``initial`` rule where it has one (e.g. an attitude from the first vector pair),
        else :attr:`x0`."""
        if self.declaration.initial is None:
            return self.x0
        x0 = np.asarray(self.declaration.initial(record), dtype=float)
        if x0.shape != (self.n,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"model {self.name!r}: its initial rule gave {x0!r}, not {self.n} "
                             "finite values")
        return tuple(float(v) for v in x0)

    def gap_rate_weight(self):
        """``Q_gap`` across a bridged gap: none (a declared model's Q alone covers a gap)."""
        return np.zeros((self.n, self.n))

    @property
    def s_bar_names(self):
        """The named ``S_bar`` weightings of the model: ``"identity"``, and ``"attitude"``
        (the angles only) where it declares an attitude."""
        return ("identity", "attitude") if self.attitude else ("identity",)

    def s_bar(self, S_bar):
        """Eq. 15's ``S_bar``: a name of :attr:`s_bar_names`, n diagonal values or an n x n
        matrix."""
        if isinstance(S_bar, str):
            if S_bar not in self.s_bar_names:
                raise ValueError(f"S_bar for the model {self.name!r} must be one of "
                                 f"{self.s_bar_names}, {self.n} diagonal values or a "
                                 f"{self.n}x{self.n} matrix; got {S_bar!r}")
            return np.diag([1.0] * 3 + [0.0] * 3) if S_bar == "attitude" else np.eye(self.n)
        a = np.asarray(S_bar, dtype=float)
        return np.diag(a) if a.ndim == 1 else a

    def default_tuning(self, dt):
        """``P0, Q, R`` for a sample interval ``dt`` (s): the declared matrices, or from the
        states' ``sigma0`` and ``walk`` (Q = walk^2 dt) and the measurements' ``sigma``."""
        d = self.declaration
        P0 = d.P0 if d.P0 is not None else np.diag([float(s.sigma0) ** 2 for s in d.states])
        Qs = d.Q if d.Q is not None else np.diag([float(s.walk) ** 2 for s in d.states])
        R = d.R if d.R is not None else np.diag([float(m.sigma) ** 2 for m in d.measurements])
        return np.array(P0, dtype=float), np.array(Qs, dtype=float) * float(dt), \
            np.array(R, dtype=float)

    def _args_f(self, x, u, dt):
        return (_vector(x, self.n, "x"), _vector(u, len(self.inputs), "u"), float(dt), self.p)

    def _args_h(self, x, s):
        return (_vector(x, self.n, "x"), _vector(s, len(self.signals), "s"), self.p)

    def _fill(self, fn, args, out):
        fn(*args, out)
        return out

    def f(self, x, u, dt):
        """The discrete map ``x_{k+1} = f(x_k, u_k)`` over ``dt`` s -> (n,)."""
        return self._fill(self.generated.f, self._args_f(x, u, dt), np.empty(self.n))

    def F(self, x, u, dt):
        """Jacobian ``df/dx`` -> (n, n)."""
        return self._fill(self.generated.F, self._args_f(x, u, dt), np.zeros((self.n, self.n)))

    def f_hessians(self, x, u, dt):
        """Hessians ``d2f_i/dx2`` -> (n, n, n)."""
        return self._fill(self.generated.f_hessians, self._args_f(x, u, dt),
                          np.zeros((self.n, self.n, self.n)))

    def h(self, x, s):
        """The measurements -> (m,)."""
        return self._fill(self.generated.h, self._args_h(x, s), np.empty(self.m))

    def H(self, x, s):
        """Jacobian ``dh/dx`` -> (m, n)."""
        return self._fill(self.generated.H, self._args_h(x, s), np.zeros((self.m, self.n)))

    def h_hessians(self, x, s):
        """Hessians ``d2h_i/dx2`` -> (m, n, n)."""
        return self._fill(self.generated.h_hessians, self._args_h(x, s),
                          np.zeros((self.m, self.n, self.n)))

    def expressions(self):
        """The sympy expressions (:func:`expressions`), for display."""
        return expressions(self.declaration)


def model(name, states, measurements, rate=None, step=None, inputs=(), signals=(),
          constants=(), P0=None, Q=None, R=None, doc="", initial=None, attitude=None):
    """Declare a model and make it ready to run: checked (:func:`declaration`), derived,
    generated, imported (:func:`from_declaration`).

    Parameters and errors as :func:`declaration`.

    Returns
    -------
    Model
    """
    return from_declaration(declaration(name, states, measurements, rate, step, inputs,
                                        signals, constants, P0, Q, R, doc, initial, attitude))


def from_declaration(d):
    """The :class:`Model` of a checked :class:`Declaration`: its code generated (or found in
    the cache) and imported."""
    generated, source = generated_module(d)
    return Model(name=d.name, declaration=d, generated=generated, source=source)


def declaration(name, states, measurements, rate=None, step=None, inputs=(), signals=(),
                constants=(), P0=None, Q=None, R=None, doc="", initial=None, attitude=None):
    """Declare a model: every check that needs no derivative, nothing generated.

    Parameters
    ----------
    name : str
        A Python identifier, e.g. ``"smallsat"``.
    states : sequence of State
    measurements : sequence of Measurement
    rate : sequence of sympy expressions, optional
        The continuous dynamics ``dx/dt``; discretised as ``x + dt * rate``.
    step : sequence of sympy expressions, optional
        The discrete map ``x_{k+1}`` instead (it may use :data:`dt`). Give one of the two.
    inputs, signals, constants : sequences of Input, Signal, Constant
    P0, Q, R : array_like, optional
        Default matrices instead of those from the sigmas (``Q`` per second); each checked
        symmetric positive definite.
    doc : str
        One line on what the model is and which published model it follows.
    initial : callable, optional
        ``initial(record) -> x0``: the initial estimate from a record (a validated frame of
        the model's schema), e.g. an attitude from its first pair of vector measurements;
        default the states' ``x0``.
    attitude : ehf.models.attitude.Attitude, optional
        That the state is a 3-2-1 attitude and gyro biases, so that the MEKF runs the model
        (:mod:`ehf.models.attitude` says what it declares).

    Returns
    -------
    Declaration

    Raises
    ------
    DeclarationError
        One line naming the model and the cause.
    """
    if (rate is None) == (step is None):
        raise DeclarationError(f"model {name!r}: give the dynamics once, as rate= (continuous) "
                               "or step= (discrete)")
    states, measurements = tuple(states), tuple(measurements)
    X = sp.Matrix([getattr(s, "symbol", s) for s in states])
    try:
        dyn = sp.Matrix([sp.sympify(e) for e in (rate if rate is not None else step)])
    except (sp.SympifyError, TypeError) as exc:
        raise DeclarationError(f"model {name!r}: the dynamics are not sympy expressions "
                               f"({exc})") from None
    if rate is not None and dyn.shape == X.shape:
        dyn = X + dt * dyn
    d = Declaration(name=name, states=states, measurements=measurements, f=dyn,
                    inputs=tuple(inputs), signals=tuple(signals), constants=tuple(constants),
                    doc=doc, initial=initial, attitude=attitude)
    _check(d)
    n, m = len(states), len(measurements)
    # Q may be singular (a state without process noise); P0 and R may not
    mats = {key: None if M is None else _spd(name, key, M, size, semidefinite=key == "Q")
            for key, M, size in (("P0", P0, n), ("Q", Q, n), ("R", R, m))}
    return Declaration(**{**d.__dict__, **mats})
