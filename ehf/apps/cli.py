"""Command line: ``python -m ehf compare`` (the main job), ``simulate``, ``explore`` (the
explorer as a web page) and ``campaign`` (Monte Carlo campaigns on Dask)."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path

from ehf.filters import registry
from ehf.models import catalog
from ehf.models.cbers2 import STATE as STATE_NAMES
from ehf.runs import options as opt
from ehf.runs.options import Options

#: The defaults the command line shows and uses: those of :class:`ehf.runs.options.Options`.
DEFAULTS = Options()

EPILOG = """Units: attitude in deg, gyro biases in deg/h, throughout (P0, Q, R, gamma).
gamma's meaning depends on these units: Eq. 15 compares gamma*S_bar with P^-1."""
COMPARE_EPILOG = EPILOG + """

Exit status: 0 when every filter ran to the end; 3 when some filter stopped (it diverged,
or Eq. 15 failed under --infeasible raise): its rows up to that step are kept, the other
filters ran to the end, and metrics.csv says why (status, stopped_step, stopped_t);
4 when every filter ran to the end but the innovation gate locked one out and its P was
widened until the measurements fit again (metrics.csv: lockouts): look at the record;
1 for an input, file or parameter error (one line; --debug shows the traceback);
2 for a command line it cannot read (an unknown option, a value that is not a number);
130 on Ctrl-C, 143 on SIGTERM and 129 on SIGHUP, with --out as it was or whole."""
#: Exit status of compare when some filter stopped before the end of the record.
EXIT_STOPPED = 3
#: Exit status of compare when every filter ran to the end but the gate locked one out (its
#: P was widened to recover, ehf.core.recursion.recover_from_lockout): look at the record.
EXIT_LOOK = 4
#: ``simulate`` refuses records of more rows than this unless --force (about 6 days at
#: 2 Hz; a record needs about 1 kB of memory per row while it is made).
MAX_SIMULATED_ROWS = 1_000_000


class _Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown where there is one (not "default: None"); epilogs kept as written."""

    def _get_help_string(self, action):
        if action.default is None or action.default is argparse.SUPPRESS or \
                action.default is False or "(default" in (action.help or ""):
            return action.help
        return f"{action.help} (default: {_as_typed(action.default)})"


def _as_typed(value):
    """A default as a user would type it: 1/3 for gamma's, numbers comma-separated, 'off'."""
    if isinstance(value, float):
        if math.isinf(value):
            return "off"
        if abs(value - 1 / 3) < 1e-15:
            return "1/3"
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return ",".join(_as_typed(v) for v in value)
    return str(value)


def _floats(text, n, name):
    """Comma- or space-separated numbers; ``n`` of them, or any count (None: the model
    checks it)."""
    try:
        parts = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} needs {n or 'its'} numbers, got {text!r}") \
            from None
    if n is not None and len(parts) != n:
        raise argparse.ArgumentTypeError(f"{name} needs {n} numbers, got {len(parts)}")
    return parts


def _gamma(text):
    if text == "max":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number or 'max', got {text!r}") from None


#: The --dpi a figure may have: a 15.6-inch figure at 600 dpi is 9360 pixels wide.
DPI_RANGE = (20, 600)


def _dpi(text):
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not DPI_RANGE[0] <= value <= DPI_RANGE[1]:
        raise argparse.ArgumentTypeError(f"a number of dots per inch from {DPI_RANGE[0]} to "
                                         f"{DPI_RANGE[1]}, got {text!r}")
    return int(value) if value == int(value) else value


def _gate(text):
    if text == "off":
        return math.inf
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number of standard deviations or 'off', "
                                         f"got {text!r}") from None


DESCRIPTION = """Extended H-infinity filters for CBERS-2 attitude estimation: the paper's
EKF, EHF and SOEHF (and more) on a record, simulated records, Monte Carlo campaigns and
an explorer. Run 'COMMAND --help' for a command's options."""


def _parser(prog="python -m ehf"):
    from ehf.version import __version__

    p = argparse.ArgumentParser(prog=prog, description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    debug_help = "show the traceback of an error instead of its one-line message"
    p.add_argument("--debug", action="store_true", help=debug_help)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    # --debug after the command too (ehf compare --debug x.csv): each command has it, with
    # no default of its own, so that the one given before the command is kept.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help=debug_help)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    c = sub.add_parser("compare", parents=[common], epilog=COMPARE_EPILOG,
                       formatter_class=_Help,
                       help="run EKF, EHF and SOEHF side by side on a record",
                       description="Run EKF, EHF and SOEHF on a CBERS-2 record with the paper's "
                                   "parameters (each can be overridden) and write "
                                   "estimates.csv, metrics.csv, run.json and the figures to "
                                   "--out, whole or not at all.")
    c.add_argument("data", nargs="?", default=None,
                   help="record CSV of the ehf.data schema, or 'default'/'stress' for a shipped "
                        "record (default: the shipped one-orbit record)")
    c.add_argument("--out", default="out",
                   help="output folder: created if absent, replaced whole if it holds an earlier "
                        "ehf output (its run.json) and nothing else; anything else is refused "
                        "unless --force (never one that holds the input record)")
    c.add_argument("--force", action="store_true",
                   help="replace --out even if it is not an earlier ehf output")
    c.add_argument("--filters", default=",".join(registry.PAPER),
                   help=f"comma-separated subset of {', '.join(registry.NAMES)}, each once")
    d = DEFAULTS
    c.add_argument("--gamma", type=_gamma, default=d.gamma,
                   help="performance parameter of Eqs. 6 and 15 (deg, deg/h units), or 'max': "
                        "the largest gamma for which Eq. 15 holds at every step of every chosen "
                        "H-infinity filter's whole run (ehf.gamma_limit, to 1 %%)"),
    c.add_argument("--eta", type=float, default=d.eta,
                   help="forgetting factor of Eq. 14, 0 < eta <= 1 (SOEHF)")
    c.add_argument("--xi", type=float, default=d.xi,
                   help="regularisation of Eq. 13, > 0 (SOEHF)")
    c.add_argument("--lambda0", type=float, default=d.lambda0,
                   help="initial Lagrange multiplier, every component (SOEHF)")
    c.add_argument("--model", default=catalog.DEFAULT, metavar="NAME",
                   help=f"the model: one shipped ({', '.join(catalog.names())}; 'list' says "
                        "what each is), a module path (mypkg.mysat) or a .py file defining "
                        "'model', a declaration (ehf.models.declare)")
    c.add_argument("--tuning", metavar="FILE", default=None,
                   help="TOML file giving P0, Q and/or R, each a matrix (rows) or its diagonal, "
                        "in the state's units (CBERS-2: deg^2, (deg/h)^2; Q per step of the "
                        "record's median interval) and the measurements' for R (default: the "
                        "model's tuning for the record's interval; run.json records the "
                        "matrices used)")
    c.add_argument("--x0", type=lambda s: _floats(s, None, "--x0"), default=None,
                   help="initial estimate, comma-separated (negative values work too: "
                        "--x0 -1,0,0,5,4,2): CBERS-2's phi theta psi (deg) eps_x eps_y eps_z "
                        f"(deg/h), another model's state in its units (default: the paper's "
                        f"{_as_typed(d.model().x0)} for CBERS-2, another model's own rule)")
    c.add_argument("--S-bar", dest="S_bar", default=d.S_bar,
                   help="error weight of Eq. 15: 'identity' (paper), 'attitude' "
                        "(diag 1 1 1 0 0 0), 'si' (identity on errors in rad and rad/s) "
                        "or six diagonal values")
    c.add_argument("--G", choices=opt.G_CHOICES, default=d.G,
                   help="G_k of Eq. 13, undefined in the paper: M_k or identity")
    c.add_argument("--infeasible", choices=opt.POLICIES, default=d.infeasible,
                   help="Eq. 15 policy: where it fails, run the step with margin*gamma_max "
                        "(bound), stop (raise) or run an EKF step (ekf); or run an EKF step "
                        "wherever the a-priori condition lacks a margin (guard)")
    c.add_argument("--margin", type=float, default=d.margin,
                   help="fraction of the step's largest feasible gamma used by 'bound'")
    c.add_argument("--kinematics", choices=opt.KINEMATICS, default=d.kinematics,
                   help="Eq. 16 from the 3-2-1 kinematics, or as printed in the paper")
    c.add_argument("--dss", choices=opt.DSS_FORMS, default=d.dss,
                   help="Eq. 17 sun vector: first-order rotation, or as printed")
    c.add_argument("--gate", type=_gate, default=d.gate,
                   help="innovation gate: reject a measurement whose residual exceeds this many "
                        "predicted standard deviations, sqrt(H P H^T + R); 'off' for none")
    c.add_argument("--impossible", choices=("raise", "missing"), default="raise",
                   help="physically impossible values in the record (angles beyond +-180 deg): "
                        "stop with their line, or treat them as missing and count them")
    c.add_argument("--engine", choices=opt.ENGINES, default=opt.ENGINE,
                   help="numba (compiled), numpy (the generic reference filters), or auto: "
                        "numba when installed")
    c.add_argument("--no-figures", action="store_true", help="skip the figures")
    from ehf.apps.plots import DPI, FORMATS
    c.add_argument("--format", dest="figure_format", choices=FORMATS, default=FORMATS[0],
                   help="the figures' file format")
    c.add_argument("--dpi", type=_dpi, default=DPI,
                   help="the figures' resolution, dots per inch (PNG; what a PDF or SVG "
                        "rasterises)")
    c.add_argument("--quiet", action="store_true", help="no progress output")

    from ehf.models.cbers2.simulate import SCENARIOS
    s = sub.add_parser("simulate", parents=[common], formatter_class=_Help,
                       help="simulate a CBERS-2-like record with ground truth",
                       description="Simulate a record (see ehf.models.cbers2.simulate and data/README.md).")
    s.add_argument("--scenario", choices=tuple(SCENARIOS), default="default",
                   help="the shipped default or stress record's settings, or one where the "
                        "filters' assumptions are wrong (ehf.models.cbers2.simulate.MISSPECIFIED)")
    s.add_argument("--model", default=catalog.DEFAULT, metavar="NAME",
                   help=f"the model whose record to simulate: {', '.join(catalog.names())} "
                        "or a module path defining 'model' and 'simulate'")
    s.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    s.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    s.add_argument("--dt", type=float, default=None,
                   help="sample interval, s (default: the scenario's)")
    s.add_argument("--out", required=True, help="CSV file to write (replaced whole)")
    s.add_argument("--force", action="store_true",
                   help=f"allow records of more than {MAX_SIMULATED_ROWS:,} rows")
    _campaign_parser(sub, SCENARIOS, common)

    e = sub.add_parser("explore", parents=[common], formatter_class=_Help,
                       help="serve the gamma/eta/xi explorer as a web page (127.0.0.1 only)",
                       description="Serve the explorer (ehf.apps.explorer) as a web page with Voilà, "
                                   "without JupyterLab, on 127.0.0.1 with a token; open the "
                                   "printed address in a browser. Ctrl-C stops it (exit 0). "
                                   "Needs voila: pip install -r environment.txt (or the "
                                   "package's 'explore' extra, pip install 'ehf[explore]').")
    e.add_argument("--model", default=catalog.DEFAULT, metavar="NAME",
                   help=f"the model whose records to explore: {', '.join(catalog.names())}, a "
                        "module path or a .py file defining 'model' (and 'simulate' where "
                        "it ships no record)")
    e.add_argument("--port", type=int, default=0, help="port to listen on (0: a free one)")
    e.add_argument("--token", default=None,
                   help="the token the page asks for (default: a new random one)")
    e.add_argument("--startup-seconds", type=float, default=60.0,
                   help="how long to wait for the server to come up before giving up")
    from ehf.apps import docs       # python -m ehf docs: its parser and command live there
    docs.add_parser(sub, common)
    return p


CAMPAIGN_EPILOG = """Every run (configuration x seed; a configuration is a scenario, filter and set of
options) goes into --store as it finishes: one row per run, filter and state, with its
status (ok, diverged, failed with the error). Running the same command again skips every
run already stored and completes the rest, so a campaign killed at any point resumes with
the same command, having lost only the runs in flight. Without --scheduler a local Dask
cluster (one worker process per core, on 127.0.0.1 only) is started and stopped; with
--in-process the runs go on threads in this process (a small campaign's filters take less
time than the cluster's start, and the command says so).

A --spec TOML file may give any of: store, scenario, filters, gamma, S_bar, infeasible,
seeds ("A:B" or N), duration, workers, scheduler, engine, and an [options] table of
ehf.runs.options.Options fields (eta, xi, gate, ...); command-line values override it.

Exit status: 0 when every run of the campaign is stored and ran to the end; 3 when some
run diverged or failed (stored with its reason); 1 for an input, store or connection
error; 2 for a command line it cannot read; 130 when interrupted, 143 on SIGTERM
(every finished run is stored: run again to resume)."""
#: The keys a campaign's --spec file may hold (the command-line names, and [options]).
SPEC_KEYS = ("store", "model", "scenario", "filters", "gamma", "S_bar", "infeasible", "seeds",
             "duration", "workers", "scheduler", "engine", "options")


def _campaign_parser(sub, scenarios, common):
    k = sub.add_parser("campaign", parents=[common], epilog=CAMPAIGN_EPILOG,
                       formatter_class=_Help,
                       help="a resumable Monte Carlo campaign on Dask, into a Parquet store",
                       description="Run scenarios x filters x gamma x S_bar x seeds of simulated "
                                   "records on a Dask cluster and store every run's metrics "
                                   "(ehf.studies.campaign); print a summary per configuration.")
    k.add_argument("--store", help="required (here or as store in --spec): the result store "
                                   "folder, created if absent; an existing one is resumed")
    k.add_argument("--spec", help="TOML file with the campaign (see below)")
    k.add_argument("--model", metavar="NAME",
                   help=f"the model ({', '.join(catalog.names())}, a module path or a .py "
                        "file defining 'model' and 'simulate'; default: cbers2)")
    k.add_argument("--scenario", nargs="+", metavar="NAME",
                   help=f"scenarios, of {', '.join(scenarios)} (default: default)")
    k.add_argument("--filters", help=f"comma-separated subset of {', '.join(registry.NAMES)} "
                                     f"(default: {','.join(registry.PAPER)})")
    k.add_argument("--gamma", nargs="+", type=float, metavar="G",
                   help=f"gamma values (default: {DEFAULTS.gamma:.6g})")
    k.add_argument("--S-bar", dest="S_bar", nargs="+", metavar="NAME",
                   help=f"S_bar choices: {', '.join(opt.S_BAR)} or six comma-separated "
                        f"diagonal values (default: {DEFAULTS.S_bar})")
    k.add_argument("--infeasible", nargs="+", choices=opt.POLICIES, metavar="POLICY",
                   help=f"Eq. 15 policies, of {', '.join(opt.POLICIES)} "
                        f"(default: {DEFAULTS.infeasible})")
    k.add_argument("--seeds", help="N for seeds 0..N-1, or A:B for A..B-1 (default: 10)")
    k.add_argument("--duration", type=float, help="record length, s (default: the scenario's)")
    k.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    k.add_argument("--scheduler", metavar="ADDRESS",
                   help="use a running Dask scheduler, e.g. tcp://127.0.0.1:8786, instead of "
                        "starting a local cluster")
    k.add_argument("--in-process", action="store_true",
                   help="run on threads in this process, without Dask's cluster: faster for "
                        "a campaign whose filters take less time than a local cluster takes "
                        "to start (the command says when)")
    k.add_argument("--engine", choices=opt.ENGINES, help="as for compare (default: auto)")
    k.add_argument("--compact", action="store_true",
                   help="merge the store's parts into one file at the end")
    k.add_argument("--quiet", action="store_true", help="no progress output")


def _s_bar(text):
    if text in opt.S_BAR:
        return text
    try:
        return _floats(text, 6, "--S-bar")
    except argparse.ArgumentTypeError as exc:
        if re.fullmatch(r"[-+0-9.eE, ]*", text):          # numbers, but not six of them
            raise ValueError(f"--S-bar: {exc}") from None
        names = ", ".join(opt.S_BAR)
        raise ValueError(f"--S-bar: {text!r} is neither a name ({names}) nor 6 numbers "
                         f"(the diagonal, comma-separated)") from None


class _Progress:
    """Progress on stderr: one updating line on a terminal, plain lines otherwise."""

    def __init__(self, quiet, filters):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.done = {name: -1 for name in filters}
        self.lock = threading.Lock()        # the filters report from their threads
        self.probes = 0

    def say(self, text):
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    def probe(self, name, i, gamma, feasible):
        """One whole run of the ``--gamma max`` bisection (:func:`ehf.runs.pipeline.limit_on_arrays`):
        a line each, rewritten in place on a terminal."""
        if self.quiet:
            return
        self.probes += 1
        text = (f"  gamma = max: {name} run {i} at gamma {gamma:.4g}: "
                f"{'Eq. 15 held throughout' if feasible else 'Eq. 15 failed'}")
        print(f"\r\033[K{text}" if self.tty else text, end="" if self.tty else "\n",
              file=sys.stderr, flush=True)

    def __call__(self, name, k, n):
        if self.quiet:
            return
        percent = 100 * k // max(n, 1)
        with self.lock:
            # Never backwards: a report that comes late (another thread's print was
            # first) or a filter's run started over does not lower what was shown.
            if self.tty:
                if self.probes:                     # the bisection's line stays above
                    print(file=sys.stderr)
                    self.probes = 0
                self.done[name] = max(self.done[name], percent)
                line = "  ".join(f"{f} {max(p, 0):3d}%" for f, p in self.done.items())
                end = "\n" if all(p == 100 for p in self.done.values()) else ""
                print(f"\r  {line}", end=end, file=sys.stderr, flush=True)
            elif percent // 25 > self.done[name] // 25 or (percent == 100 and
                                                            self.done[name] < 100):
                self.done[name] = percent
                print(f"  {name} {percent}%", file=sys.stderr, flush=True)


def _compile_notice(engine, progress, model=None):
    """Say that the filters compile now, where their loop (CBERS-2's, or a declared
    ``model``'s) is not in the cache yet."""
    if engine != "numba":
        return
    from ehf.filters import fast
    if not fast.compiled_before(model):
        what = "" if model is None or model.name == "cbers2" else f" for the model {model.name}"
        progress.say(f"compiling the filters{what} for this machine (first use only, about "
                     f"{fast.COMPILE_SECONDS} s)")


def compare(args):
    from ehf import data
    from ehf.apps import outputs
    from ehf.runs import pipeline
    from ehf.core import recursion
    from ehf.core.recursion import FilterError

    if args.model == "list":
        print(_model_list())
        return 0
    source = args.data or "default"
    shipped = data.MODEL_RECORDS.get(args.model, {})
    path = data.shipped(source, args.model) if source in shipped else Path(source)
    filters = registry.check(f.strip() for f in args.filters.split(",") if f.strip())
    options = Options(gamma=args.gamma, eta=args.eta,
                      xi=args.xi, lambda0=args.lambda0,
                      x0=args.x0, S_bar=_s_bar(args.S_bar), G=args.G,
                      infeasible=args.infeasible, margin=args.margin,
                      kinematics=args.kinematics, dss=args.dss, gate=args.gate,
                      model_name=args.model)
    model = options.model()
    tuning = {} if args.tuning is None else _tuning(args.tuning, model)
    options = options.replace(**tuning)
    engine = opt.resolve_engine(args.engine)
    # Checked before the run; nothing is created until the results are written.
    out = outputs.OutputDir(args.out, force=args.force, keep=[path])
    record = data.load(path, impossible=args.impossible, model=model)
    progress = _Progress(args.quiet, filters)
    progress.say(f"{path}: {len(record)} samples over "
                 f"{record['t'].iloc[-1] - record['t'].iloc[0]:.0f} s")
    _compile_notice(engine, progress, model)
    start = time.perf_counter()
    try:
        # The raw results are not kept: on a long record they hold more than the tables.
        estimates, metrics = pipeline.compare(record, filters, options, engine=engine,
                                              progress=progress, probe=progress.probe)[:2]
    except FilterError as exc:
        raise ValueError(str(exc)) from None
    if options.gamma == opt.GAMMA_MAX:
        hinf = [f for f in filters if registry.is_hinf(f)]
        limit = float(metrics.loc[metrics["filter"].isin(hinf), "gamma"].max()) if hinf else 0.0
        options = options.replace(gamma=limit)
        print(f"gamma = max: {limit:.6g}, the largest gamma for which Eq. 15 held at every "
              f"step of the whole run ({', '.join(hinf) or 'no H-infinity filter'})")
    first = metrics.drop_duplicates("filter").set_index("filter")
    stopped = first.query("status != 'ok'")
    for message in stopped["message"]:
        print(f"warning: {message}; its rows up to that step are kept", file=sys.stderr)
    status = {f: {"status": r.status, "stopped_step": int(r.stopped_step),
                  "stopped_t": None if r.status == "ok" else float(r.stopped_t),
                  "rejected": int(r.rejected), "lockouts": int(r.lockouts)}
              for f, r in first.iterrows()}
    locked = first.query("status == 'ok' and lockouts > 0")
    for f, r in locked.iterrows():
        print(f"warning: the innovation gate locked {f} out {int(r.lockouts)} time(s) (a row "
              f"that had fitted, then rejected {recursion.LOCKOUT} times in a row); P was "
              f"widened until the "
              f"measurements fit again: look at the record there (rejected, data_quality)",
              file=sys.stderr)
    # What a reader needs to run it again: P0, Q and R as used (the defaults depend on the
    # record's interval), and where they came from.
    dt = pipeline.arrays(record, model=model).dt_nominal
    used = dict(options.as_dict(), **dict(zip(TUNING_KEYS, options.matrices(dt))))
    source = {"file": None if args.tuning is None else str(args.tuning),
              "sha256": None if args.tuning is None else outputs.sha256(args.tuning),
              "given": [k for k in TUNING_KEYS if k in tuning],
              "default": [k for k in TUNING_KEYS if k not in tuning],
              "dt_nominal": dt}
    progress.say(f"writing {out.out}")
    with out:
        outputs.write_csv(data.format_frame_for_csv(estimates), out.path("estimates.csv"),
                          float_format=data.FLOAT_FORMAT)
        outputs.write_csv(metrics, out.path("metrics.csv"), float_format="%.6g")
        if not args.no_figures:
            from ehf.apps import plots
            progress.say("drawing the figures")
            footer = plots.provenance(record=path.name, options=options, engine=engine)
            plots.save_all(estimates, record, out.staging, footer=footer, model=model,
                           fmt=args.figure_format, dpi=args.dpi)
        out.describe(record=path, rows=len(record), options=used, engine=engine,
                     status=status, tuning=source)
    progress.say(f"done in {time.perf_counter() - start:.1f} s")
    print(_summary(metrics, record))
    for p in out.written:
        print(f"wrote {p}")
    return EXIT_STOPPED if len(stopped) else EXIT_LOOK if len(locked) else 0


def _model_list():
    """The shipped models, one line each: name, sizes and what it is."""
    lines = []
    for name in catalog.names():
        m = catalog.get(name)
        doc = getattr(getattr(m, "declaration", None), "doc", "") or \
            "Silva, Kuga & Zanardi's CBERS-2 model, Eqs. 16-17 (the default)"
        lines.append(f"{name:10s} {m.n} states, {m.m} measurements: {doc}")
    lines.append("or a module path / .py file that defines 'model' (ehf.models.declare)")
    return "\n".join(lines)


def _summary(metrics, record=None):
    """The text the main job prints: the RMSE table and what the reader must know about it."""
    from ehf import data
    from ehf.core import recursion

    notes = []
    first = metrics.drop_duplicates("filter").set_index("filter")
    if record is not None and data.too_short(record):
        return (f"the record has {len(record)} samples, too few for the metrics (at least "
                f"{data.MIN_SAMPLES}: the scored window is the second half); estimates written")
    if "gaps" in first and first["gaps"].iloc[0]:
        notes.append(f"{int(first['gaps'].iloc[0])} gap(s) in the record, the longest "
                     f"{first['longest_gap'].iloc[0]:.4g} s: bridged in sub-steps no longer than "
                     f"the median interval")
    if "rejected" in first and first["rejected"].any():
        counts = ", ".join(f"{f} {int(n)}" for f, n in first["rejected"].items())
        notes.append(f"innovation gate ({recursion.GATE:g} sigma unless --gate) rejected "
                     f"measurements: {counts}")
    if "lockouts" in first and first["lockouts"].any():
        counts = ", ".join(f"{f} {int(n)}" for f, n in first["lockouts"].items() if n)
        notes.append(f"the gate locked filters out (P widened until the measurements fit "
                     f"again; look at the record there): {counts}")
    if "data_quality" in first and first["data_quality"].iloc[0]:
        notes.append("data quality (the filters ran on the record as it is; check the sensor): "
                     + first["data_quality"].iloc[0])
    impossible = getattr(record, "attrs", {}).get("impossible", {}) if record is not None else {}
    if any(impossible.values()):
        notes.append("impossible values treated as missing: " +
                     ", ".join(f"{c} {n}" for c, n in impossible.items() if n))
    if "rmse" in metrics:
        from ehf.runs.metrics import rmse_table
        table = rmse_table(metrics)
        feas = first["feasible_share"]
        table["feasible"] = feas
        table["nominal"] = first["nominal_share"]
        w = metrics.iloc[0]
        cbers = tuple(dict.fromkeys(metrics["state"])) == STATE_NAMES
        units = ("deg for angles, deg/h for biases" if cbers else ", ".join(f"{s} in {u}" for s, u in dict(
                     zip(metrics["state"], metrics["unit"])).items()))
        head = (f"RMSE against truth, t in [{w.t_from:.0f}, {w.t_to:.0f}] s "
                f"({units}); share of steps where Eq. 15 held "
                f"('feasible') and\nwhere the filter ran its own gamma ('nominal'; the others "
                f"were bounded or EKF steps, see --infeasible)")
        text = head + "\n" + table.to_string(float_format=lambda v: f"{v:.4g}")
        if (feas < 1).any() and cbers:
            notes.append("Eq. 15 failed at some steps: see --infeasible for what those steps did.\n"
                         "In deg and deg/h units the paper's gamma = 1/3 is far above what Eq. 15 "
                         "allows; try a smaller --gamma,\n--S-bar attitude, or --S-bar si (gamma "
                         "applied to errors in rad and rad/s).")
        elif (feas < 1).any():
            notes.append("Eq. 15 failed at some steps: see --infeasible for what those steps did.\n"
                         "gamma's scale is the inverse square of the state's units, so the "
                         "paper's 1/3 means nothing for this model;\n--gamma max finds the "
                         "largest gamma its whole run allows.")
    else:
        text = "innovation statistics (no truth in the record)\n" + \
            metrics.drop(columns=["message"]).to_string(index=False)
    return "\n".join([text] + notes)


def simulate(args):
    from ehf import data
    from ehf.models.cbers2 import simulate as sim
    if args.model != catalog.DEFAULT and args.scenario != "default":
        raise ValueError(f"--scenario is CBERS-2's; the model {args.model!r} has its own "
                         "default only")
    sc = sim.SCENARIOS[args.scenario]
    changes = {k: v for k, v in (("seed", args.seed), ("duration", args.duration), ("dt", args.dt))
               if v is not None}
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"{out}: is a directory; --out names the CSV file to write")
    duration = changes.get("duration", sc.duration)
    dt = changes.get("dt", sc.dt)
    if dt > 0 and duration / dt + 1 > MAX_SIMULATED_ROWS and not args.force:
        raise ValueError(f"--duration {duration:g} s at --dt {dt:g} s makes "
                         f"{duration / dt + 1:,.0f} rows, more than {MAX_SIMULATED_ROWS:,}; "
                         f"use --force if you mean it")
    if args.model == catalog.DEFAULT:
        path = data.save(sim.simulate(sc, **changes), out)
    else:
        model = catalog.get(args.model)
        path = data.save(catalog.simulator(args.model)(**changes), out, model=model)
    print(f"wrote {path}")
    return 0


def _spec(path):
    import tomllib
    try:
        with open(path, "rb") as fh:
            spec = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not a valid TOML file ({exc})") from None
    unknown = sorted(set(spec) - set(SPEC_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown}; a spec may hold {', '.join(SPEC_KEYS)}")
    return spec


#: The keys a --tuning file may hold.
TUNING_KEYS = ("P0", "Q", "R")


def _tuning(path, model):
    """The matrices a ``--tuning`` TOML file gives, ``{"P0" | "Q" | "R": array}``, checked
    against ``model``: each a matrix (a list of rows) or its diagonal (a list of numbers)
    of the model's size, symmetric, P0 and R positive definite, Q positive semidefinite.
    Any mistake is a ValueError of one line naming the file and the key."""
    import tomllib
    import numpy as np
    try:
        with open(path, "rb") as fh:
            given = tomllib.load(fh)
    except OSError as exc:
        raise ValueError(f"--tuning {path}: cannot read it: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"--tuning {path}: not a valid TOML file ({exc})") from None
    unknown = sorted(set(given) - set(TUNING_KEYS))
    if unknown:
        raise ValueError(f"--tuning {path}: unknown key(s) {', '.join(unknown)}; a tuning file "
                         f"may hold {', '.join(TUNING_KEYS)}")
    out = {}
    for key in TUNING_KEYS:
        if key not in given:
            continue
        value = given[key]
        n, of = (model.m, "measurements") if key == "R" else (model.n, "states")
        where = f"--tuning {path}: {key}"
        shape = f"{n} numbers (the diagonal) or {n} rows of {n} (the model has {n} {of})"

        def flat(v):
            return v if isinstance(v, list) else [v]
        if any(isinstance(v, (bool, str, dict)) for row in flat(value) for v in flat(row)):
            raise ValueError(f"{where} must hold numbers only: {shape}")
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where} must be {shape}; its rows differ in length") from None
        if a.ndim == 1 and a.shape == (n,):
            a = np.diag(a)
        elif a.shape != (n, n):
            got = f"{a.shape[0]} numbers" if a.ndim == 1 else \
                f"{a.shape[0]} rows of {a.shape[1]}" if a.ndim == 2 else f"shape {a.shape}"
            raise ValueError(f"{where} must be {shape}, got {got}")
        if not np.isfinite(a).all():
            raise ValueError(f"{where} must hold finite numbers")
        scale = max(1.0, float(np.abs(a).max()))
        if not np.allclose(a, a.T, rtol=1e-10, atol=1e-14 * scale):
            i, j = np.unravel_index(np.argmax(np.abs(a - a.T)), a.shape)
            raise ValueError(f"{where} is not symmetric (row {i + 1}, column {j + 1}: "
                             f"{a[i, j]:g}; row {j + 1}, column {i + 1}: {a[j, i]:g})")
        smallest = float(np.linalg.eigvalsh(a).min())
        if key != "Q" and smallest <= 0:
            raise ValueError(f"{where} is not positive definite (smallest eigenvalue "
                             f"{smallest:.3g})")
        if key == "Q" and smallest < -1e-12 * scale:
            raise ValueError(f"{where} is not positive semidefinite (smallest eigenvalue "
                             f"{smallest:.3g})")
        out[key] = a
    return out


def _numbers(values, key, args):
    """``values`` as floats, or a ValueError naming the key and where it came from."""
    out = []
    for v in values:
        try:
            if isinstance(v, bool):
                raise ValueError
            out.append(float(v))
        except (TypeError, ValueError):
            where = f"{args.spec}: {key}" if getattr(args, key, None) is None and args.spec \
                else f"--{key}"
            raise ValueError(f"{where}: {v!r} is not a number") from None
    return tuple(out)


def _listed(value):
    return None if value is None else list(value) if isinstance(value, (list, tuple)) else [value]


def campaign(args):
    try:
        from ehf.studies import campaign as cmp
    except ImportError as exc:
        raise ImportError(f"campaigns need dask, distributed and pyarrow "
                          f"(pip install -r environment.txt): {exc}") from None

    began = time.perf_counter()
    spec = _spec(args.spec) if args.spec else {}

    def given(name):
        value = getattr(args, name)
        return spec.get(name) if value is None else value

    store = given("store")
    if store is None:
        raise ValueError("campaign needs --store DIR (or store in --spec)")
    filters = given("filters") or ",".join(registry.PAPER)
    if isinstance(filters, str):
        filters = [f.strip() for f in filters.split(",") if f.strip()]
    seeds = given("seeds")
    seeds = cmp.parse_seeds(str(10 if seeds is None else seeds)) if not isinstance(seeds, list) \
        else tuple(seeds)
    model = given("model")
    try:
        options = Options(**dict(spec.get("options", {}),
                                 **({} if model is None else {"model_name": model})))
    except TypeError as exc:
        raise ValueError(f"{args.spec}: [options]: {exc}") from None
    gammas, S_bars, policies = (_listed(given(k)) for k in ("gamma", "S_bar", "infeasible"))
    spec_ = cmp.Campaign(
        scenarios=tuple(_listed(given("scenario")) or ["default"]), filters=tuple(filters),
        seeds=seeds, gammas=None if gammas is None else _numbers(gammas, "gamma", args),
        S_bars=None if S_bars is None else
        tuple(v if isinstance(v, list) else _s_bar(str(v)) for v in S_bars),
        duration=given("duration"), options=options, engine=given("engine") or opt.ENGINE,
        grid=(("infeasible", tuple(policies)),) if policies else ())
    from ehf.studies.store import Store
    store = Store(store)
    store.prepare()            # refused before the plan is printed (run_campaign checks too)
    quiet = args.quiet
    tasks = spec_.tasks()
    scheduler = cmp.IN_PROCESS if getattr(args, "in_process", False) else given("scheduler")
    if not quiet:
        workers = given("workers")
        local = f"{workers} worker(s)" if workers else "one worker per core"
        where = {None: f"a local cluster, {local}",
                 cmp.IN_PROCESS: "threads in this process"}.get(scheduler, scheduler)
        print(f"campaign: {sum(len(t.filters) for t in tasks)} runs ({len(spec_.seeds)} seeds x "
              f"{len(tasks) // len(spec_.seeds)} scenario and option sets x {len(spec_.filters)} "
              f"filters) "
              f"into {store.path}, on {where}", file=sys.stderr, flush=True)
        if scheduler is None:
            pays, seconds = cmp.cluster_pays_off(spec_, workers)
            if not pays:
                print(f"note: its filters take about {seconds:.1f} s per worker, less than a "
                      f"local cluster takes to start (about {cmp.CLUSTER_START_SECONDS:.0f} s): "
                      "--in-process runs it sooner", file=sys.stderr, flush=True)
    tty = sys.stderr.isatty()

    def say(text):
        # On a terminal the progress line is rewritten in place: clear it first.
        if not quiet:
            print(("\r\033[K" if tty else "") + text, file=sys.stderr, flush=True)

    report = cmp.run_campaign(spec_, store, scheduler=scheduler,
                              workers=given("workers"),
                              progress=None if quiet else cmp.print_progress, say=say)
    if not quiet and tty:
        print(file=sys.stderr)
    if args.compact:
        store.compact()
    rows = cmp.stored_rows(spec_, store)
    table = cmp.summary(rows)
    print("runs per configuration and mean RMSE over the runs that finished (deg, deg/h):")
    print(table.to_string(float_format=lambda v: f"{v:.4g}"))
    wall = time.perf_counter() - began
    if report.replaced:
        print(f"{report.replaced} worker(s) left the cluster during the campaign (died or "
              f"restarted); their runs were run again elsewhere or stored as failed")
    if report.workers:
        start, who = (("the threads", "thread(s)") if scheduler == cmp.IN_PROCESS
                      else ("the cluster", "worker(s)"))
        print(f"{report.progress.done} runs in {wall:.1f} s wall time ({report.start_s:.1f} s "
              f"starting {start} and the compiled filters, {report.wall_s:.1f} s running "
              f"on {report.workers} {who}); kernel time {report.kernel_s:.1f} s, running "
              f"/ (kernel / workers) = {report.overhead:.2f}")
    else:
        print(f"nothing to run: all {report.progress.total} runs were in the store; "
              f"{wall:.1f} s wall time")
    bad = table["diverged"].sum() + table["failed"].sum()
    return EXIT_STOPPED if bad else 0


def explore(args):
    from ehf.apps import served
    try:
        model = args.model
        if model.endswith(".py") or "/" in model:      # the server runs in its own folder
            model = str(Path(model).resolve())
        catalog.get(model)                              # a bad name fails here, in one line
        return served.explore(args.port, args.token, args.startup_seconds, model=model)
    except served.ServerError as exc:
        raise OSError(str(exc)) from None


def _docs(args):
    from ehf.apps import docs
    return docs.main(args)


_NEGATIVE = re.compile(r"^-[\d.]")


def _join_negative_values(argv):
    """``--x0 -1,0,...`` as ``--x0=-1,0,...``: argparse reads a leading '-' as an option."""
    argv = list(argv)
    out = []
    i = 0
    while i < len(argv):
        if argv[i] in ("--x0", "--S-bar") and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived: the command stops as on Ctrl-C (:func:`stop_signals`)."""

    def __init__(self, signum):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


@contextlib.contextmanager
def stop_signals():
    """While a command runs, SIGTERM and SIGHUP (``kill``, ``timeout``, a batch scheduler,
    a closed terminal) raise :class:`Terminated`, a KeyboardInterrupt: whatever Ctrl-C
    cleans up (staging folders, temporary files, a local cluster) is cleaned up for them
    too. A signal the caller set to be ignored (``nohup``) stays ignored; the previous
    handlers come back at the end."""
    def stop(signum, frame):
        raise Terminated(signum)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for name in ("SIGTERM", "SIGHUP"):
            sig = getattr(signal, name, None)
            if sig is not None and signal.getsignal(sig) is not signal.SIG_IGN:
                previous[sig] = signal.signal(sig, stop)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class _ReaderMayLeave:
    """Standard output that a reader may stop reading (``ehf compare | head -1``): once the
    pipe is closed, what is printed goes nowhere and the command carries on, so its
    outputs are written whole and its exit status is its own, not a "Broken pipe"."""

    def __init__(self, stream):
        self.stream, self.gone = stream, False

    def _leave(self):
        self.gone = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)   # so the interpreter's last flush
            os.dup2(devnull, self.stream.fileno())       # finds somewhere to write
            os.close(devnull)

    def write(self, text):
        if not self.gone:
            try:
                return self.stream.write(text)
            except BrokenPipeError:
                self._leave()
        return len(text)

    def flush(self):
        if not self.gone:
            try:
                self.stream.flush()
            except BrokenPipeError:
                self._leave()

    def __getattr__(self, name):
        return getattr(self.stream, name)


def main(argv=None):
    prog = "python -m ehf" if sys.argv[0].endswith("__main__.py") else "ehf"
    argv = _join_negative_values(sys.argv[1:] if argv is None else argv)
    parser = _parser(prog)
    args = parser.parse_args(argv)
    if args.command is None:                     # bare `ehf`: what it can do
        parser.print_help()
        return 0
    stdout, sys.stdout = sys.stdout, _ReaderMayLeave(sys.stdout)
    try:
        with stop_signals():
            return {"compare": compare, "simulate": simulate, "explore": explore,
                    "campaign": campaign, "docs": _docs}[args.command](args)
    except KeyboardInterrupt as stop:
        if args.debug:
            raise
        # OutputDir removed what it was staging: --out holds the earlier output, or this
        # run's complete one if the interrupt came after the swap. A campaign's store
        # holds every run that finished.
        what = stop if isinstance(stop, Terminated) else "interrupted"
        print(f"{what}: " + ("the store holds every finished run; run the same command "
                             "again to resume" if args.command == "campaign" else
                             "--out holds the earlier output or this run's complete one, "
                             "never a mix"), file=sys.stderr)
        return 128 + getattr(stop, "signum", signal.SIGINT)    # 130, 143 (TERM), 129 (HUP)
    except (ValueError, OSError, ImportError) as exc:
        # Input, file-system and parameter mistakes (RecordError and OutputError are
        # ValueErrors): one line, no traceback unless asked for.
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        sys.stdout = stdout
