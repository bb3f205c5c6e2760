"""The ladder: the field's filters on one harness, scored by what each one promises.

EKF, UKF, MEKF, EHF and SOEHF run on the same seeded records of each scenario, and every run
is scored against truth: RMSE and maximum error, NEES against its chi-square band (does the
filter's P tell the truth?), the energy ratio J of Eq. 6 against the H-infinity bound 1/gamma,
and the cost per step. Notebook 5 (``notebooks/05_ladder.ipynb``) is built from these
functions.

The records
-----------
To keep the study within a notebook's time budget every record is a window of
:data:`DURATION` s of its scenario's orbit, starting :data:`START` s after the ascending node
(:func:`window`): the sunlit pass, where the DSS come into view about 150 s into the window
(without an eclipse). The scenario's events keep their place in the orbit: the stress
scenario's first DSS outage falls at 200-600 s of the window, the slew
(:data:`ehf.models.cbers2.simulate.SLEW`) at 500-800 s. Scores are over the second half of each window
(:func:`ehf.runs.metrics.converged_window`), 450-900 s.

Another model that declares an attitude (:class:`ehf.models.attitude.Attitude`: its MEKF,
and its first three states its angles) runs the same ladder on its simulator's own records:
``run(model="smallsat")``, one scenario, ``"default"``.

Settings (honest ones)
----------------------
* EKF, UKF, MEKF: the default tuning (:func:`ehf.models.cbers2.tuning.default_tuning`).
* EHF and SOEHF: for each S_bar of :data:`S_BARS`, gamma = :data:`GAMMA_FRACTION` x the
  whole-record limit (:func:`ehf.runs.pipeline.gamma_limit`, to 5 %) of the scenario's first record; the
  default Eq. 15 policy (``"guard"``) handles the steps of other records where it fails, and
  ``nominal_share`` says how often gamma ran.
* The large-initial-error scenario (``large_yaw``, 30 deg of yaw) tells every filter that
  its yaw is unknown: P0's yaw standard deviation is :data:`LARGE_YAW_SIGMA` deg.
* Every filter runs on every record, the UKF included (its compiled loop, :func:`ehf.filters.ukf.compiled_loop`,
  costs a few times the EKF per step). ``ukf_runs`` and ``ukf_scenarios`` can still restrict it,
  e.g. for the numpy engine, where it costs about 0.3 ms per step.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ehf.filters import registry
from ehf.models.cbers2 import simulate as sim
from ehf.runs import metrics, pipeline, scoring
from ehf.models.cbers2 import OMEGA0, STATE
from ehf.runs.options import ENGINE, Options, resolve_engine
from ehf.studies import plan
from ehf.studies.stats import paired_bootstrap
from ehf.core.recursion import FilterError

#: The filters of the ladder, in its order.
FILTERS = registry.LADDER
#: Where each record starts in its scenario's orbit (s after the ascending node) and its length.
START, DURATION = 1300.0, 900.0
#: The Eq. 15 weightings the H-infinity filters run with.
S_BARS = ("identity", "attitude")
#: gamma as a share of the whole-record limit of the scenario's first record.
GAMMA_FRACTION = 0.5
#: Records of each scenario the UKF runs on, and the scenarios it runs in (None: all).
UKF_RUNS = None
UKF_SCENARIOS = None
#: P0's yaw standard deviation (deg) in the large-initial-error scenario.
LARGE_YAW_SIGMA = 30.0
#: Seeds of the ladder's records: ``BASE_SEED, BASE_SEED + 1, ...``.
BASE_SEED = 5000
#: Bootstrap resamples and seed of the paired intervals.
#: The misspecified scenarios of the ladder (``ehf.models.cbers2.simulate.MISSPECIFIED`` but large_yaw).
MISSPECIFIED = ("noise3x", "heavy_tails", "arw3x", "bias_ramp", "misaligned")


def window(scenario, start=START, duration=DURATION):
    """``scenario`` from ``start`` s after its ascending node, for ``duration`` s.

    The orbit, the sun and every timed event (DSS outages, the slew) keep their place in the
    orbit; the true attitude's slow sinusoids and the bias walk are random anyway.
    """
    outages = tuple((a - start, b - start) for a, b in scenario.dss_outages
                    if b > start and a < start + duration)
    slew = scenario.slew
    if slew is not None:
        slew = (slew[0] - start,) + tuple(slew[1:])
    return replace(scenario, duration=float(duration), epoch_jd=scenario.epoch_jd + start / 86400.0,
                   arg_latitude0=scenario.arg_latitude0 + np.degrees(OMEGA0 * start),
                   dss_outages=outages, slew=slew)


def large_yaw_options(options=Options(), sigma=LARGE_YAW_SIGMA, dt=0.5):
    """``options`` with P0's yaw standard deviation set to ``sigma`` deg (the rest default)."""
    P0 = options.matrices(dt)[0].copy()
    P0[2, 2] = sigma**2
    return options.replace(P0=P0)


def scenarios(names=None, model=None):
    """The ladder's scenarios: ``name -> (Scenario, Options)``, windows of :func:`window`.

    Another ``model`` than CBERS-2 (one that declares an attitude, for the MEKF and the
    attitude blocks) has one scenario, ``"default"``: its simulator's own record
    (:class:`ehf.studies.plan.ModelScenario`)."""
    if model is not None and model != "cbers2":
        from ehf.studies.plan import ModelScenario
        names = ["default"] if names is None else list(names)
        if names != ["default"]:
            raise ValueError(f"the ladder of the model {model!r} has one scenario, 'default' "
                             f"(its simulator's own record), got {names}")
        return {"default": (ModelScenario.default(model), Options(model_name=model))}
    table = {"default": (sim.DEFAULT, Options()), "stress": (sim.STRESS, Options()),
             "large_yaw": (sim.MISSPECIFIED["large_yaw"], large_yaw_options()),
             "slew": (sim.SLEW, Options())}
    table.update({n: (sim.MISSPECIFIED[n], Options()) for n in MISSPECIFIED})
    names = list(table) if names is None else list(names)
    return {n: (window(table[n][0]), table[n][1]) for n in names}


@dataclass(frozen=True)
class Variant:
    """One rung as run: its ``name`` in the tables, the ``filter``, its S_bar and gamma."""

    name: str
    filter: str
    S_bar: str = "identity"
    gamma: float = 0.0


def variants(record, options, s_bars=S_BARS, fraction=GAMMA_FRACTION, engine=ENGINE,
             filters=FILTERS):
    """The rungs for a scenario: the Kalman filters, then EHF and SOEHF per S_bar at
    ``fraction`` x the whole-record gamma limit of ``record``."""
    out = [Variant(f, f) for f in filters if not registry.is_hinf(f)]
    for S in s_bars:
        for f in filters:
            if registry.is_hinf(f):
                limit = pipeline.gamma_limit(record, f, options.replace(S_bar=S), rtol=0.05,
                                             engine=engine)
                out.append(Variant(f"{f}|{S}", f, S, fraction * limit))
    return out


def _options(variant, options):
    return options.replace(S_bar=variant.S_bar, gamma=variant.gamma)


def score(a, result, filter, disturbance, denominator, s_bars=S_BARS, model=None):
    """Scores of one run against truth, as every run is scored (:mod:`ehf.runs.scoring`).

    Parameters
    ----------
    a : ehf.runs.pipeline.Arrays
    result : ehf.core.recursion.RunResult
    filter : str
        The filter that made it.
    disturbance, denominator
        :func:`ehf.runs.scoring.energy` and :func:`ehf.runs.scoring.energy_denominator` of
        the record.

    Returns
    -------
    per_state : dict
        ``state -> (rmse, max_error)`` over the converged window
        (:func:`ehf.runs.metrics.error_scores`).
    nees : dict
        ``block -> ndarray`` of the window's steps (:func:`ehf.runs.metrics.nees_blocks`).
    J : dict
        ``S_bar name -> energy ratio`` over the whole record, each weighted by that S_bar
        (:func:`ehf.runs.scoring.energy_ratio`), its denominator computed once per record.
    """
    if model is None:
        from ehf.models import cbers2
        model = cbers2.model()
    scores = scoring.state_scores(a, result)
    per_state = {s: (float(r), float(m))
                 for s, r, m in zip(model.state, scores["rmse"], scores["max_error"])}
    nees = metrics.nees_blocks(a.t, result.x, result.P_diag, a.truth)
    J = {S: scoring.energy_ratio(result, a, disturbance, denominator, filter,
                                 model.s_bar(S)) for S in s_bars}
    return per_state, nees, J


@dataclass
class Ladder:
    """The results of :func:`run` (one or more scenarios).

    Attributes
    ----------
    errors : pandas.DataFrame
        One row per scenario, variant, run and state: ``rmse``, ``max_error``.
    runs : pandas.DataFrame
        One row per scenario, variant and run: ``filter, S_bar, gamma, bound`` (1/gamma,
        the yardstick of the figures), ``bound_applies`` (whether the promise J < 1/gamma
        covers the run at all: :func:`ehf.runs.scoring.bound_applies`),
        ``J_identity``, ``J_attitude``, ``nominal_share``, ``seconds``, ``steps``,
        ``diverged``.
    nees : dict
        ``(scenario, variant, block) -> ndarray (runs, steps)`` of NEES per step (NaN rows
        for runs that were not made or stopped).
    """

    errors: pd.DataFrame
    runs: pd.DataFrame
    nees: dict

    def __add__(self, other):
        return Ladder(pd.concat([self.errors, other.errors], ignore_index=True),
                      pd.concat([self.runs, other.runs], ignore_index=True),
                      {**self.nees, **other.nees})


def run_scenario(name, scenario, options=Options(), n_runs=30, base_seed=BASE_SEED,
                 ukf_runs=UKF_RUNS, engine=ENGINE, workers=None, rungs=None, filters=FILTERS):
    """Run the ladder on ``n_runs`` seeded records of one scenario.

    Parameters
    ----------
    name : str
    scenario : ehf.models.cbers2.simulate.Scenario
        Simulated with seeds ``base_seed ... base_seed + n_runs - 1``.
    options : Options
        The base options (the tuning) of every rung.
    ukf_runs : int, optional
        The UKF runs on the first ``ukf_runs`` records only (default None: on all).
    rungs : list of Variant, optional
        Default: :func:`variants` of the first record.

    Returns
    -------
    Ladder
    """
    if n_runs < 1:
        raise ValueError(f"n_runs must be >= 1, got {n_runs}")
    engine = resolve_engine(engine)
    model = options.model()
    if model.name != "cbers2" and not getattr(model, "attitude", False):
        raise ValueError(f"the ladder runs models that declare an attitude (its MEKF and its "
                         f"attitude and bias blocks); the model {model.name!r} declares none")
    # the first three states of every model the ladder runs are its attitude's angles
    blocks = {s: "attitude" if i < 3 else "bias" for i, s in enumerate(model.state)}
    seeds = [base_seed + i for i in range(n_runs)]
    first = plan.simulate(scenario, seeds[0])
    rungs = variants(first, options, engine=engine, filters=filters) if rungs is None else rungs

    def one(task):
        i, seed = task
        a = pipeline.arrays(plan.simulate(scenario, seed), model=model)
        disturbance = scoring.energy(a, options, engine)
        denominator = scoring.energy_denominator(disturbance)
        err_rows, run_rows, nees = [], [], {}
        for v in rungs:
            if v.filter == "ukf" and ukf_runs is not None and i >= ukf_runs:
                continue
            opts = _options(v, options)
            t0 = time.perf_counter()
            try:
                res = pipeline.run_arrays(a, v.filter, opts, engine=engine)
                failed = False
            except FilterError:
                failed = True
            seconds = time.perf_counter() - t0
            base = dict(scenario=name, variant=v.name, run=i, seed=seed)
            if failed:
                err_rows += [dict(base, state=s, block=blocks[s], rmse=np.nan,
                                  max_error=np.nan) for s in model.state]
                J = {S: np.nan for S in S_BARS}
                share, applies = np.nan, False
            else:
                per_state, nees_of, J = score(a, res, v.filter, disturbance, denominator,
                                              model=model)
                err_rows += [dict(base, state=s, block=blocks[s], rmse=r, max_error=m)
                             for s, (r, m) in per_state.items()]
                nees.update({(v.name, b): arr for b, arr in nees_of.items()})
                share = metrics.nominal_share(res.gamma_used, opts.nominal_gamma(v.filter))
                applies = scoring.bound_applies(v.filter, opts, res, a)
            run_rows.append(dict(base, filter=v.filter, S_bar=v.S_bar, gamma=v.gamma,
                                 bound=1.0 / v.gamma if v.gamma > 0 else np.inf,
                                 bound_applies=applies,
                                 J_identity=J["identity"], J_attitude=J["attitude"],
                                 nominal_share=share, seconds=seconds, steps=len(a.t),
                                 diverged=failed))
        return err_rows, run_rows, nees

    with ThreadPoolExecutor(pipeline.workers_for(n_runs, engine, workers)) as pool:
        chunks = list(pool.map(one, enumerate(seeds)))
    errors = pd.DataFrame([r for c in chunks for r in c[0]])
    runs = pd.DataFrame([r for c in chunks for r in c[1]])
    steps = int(metrics.converged_window(first["t"].to_numpy()).sum())
    nees = {}
    for v in rungs:
        for b in metrics.NEES_BLOCKS:
            arr = np.full((n_runs, steps), np.nan)
            for i, c in enumerate(chunks):
                if (v.name, b) in c[2]:
                    arr[i] = c[2][(v.name, b)]
            nees[(name, v.name, b)] = arr
    return Ladder(errors, runs, nees)


def run(names=None, n_runs=30, base_seed=BASE_SEED, ukf_runs=UKF_RUNS, engine=ENGINE,
        workers=None, ukf_scenarios=UKF_SCENARIOS, model=None):
    """:func:`run_scenario` on each of the ladder's :func:`scenarios` (default: all) of
    ``model`` (default CBERS-2); the UKF on ``ukf_runs`` records (None: all) of
    ``ukf_scenarios`` (None: all)."""
    out = None
    for name, (scenario, options) in scenarios(names, model).items():
        part = run_scenario(name, scenario, options, n_runs, base_seed,
                            ukf_runs if ukf_scenarios is None or name in ukf_scenarios else 0,
                            engine, workers)
        out = part if out is None else out + part
    return out


# ----------------------------------------------------------------------------- the tables

def summary_errors(errors):
    """Per run: the RMS over the three angles (deg) and over the three biases (deg/h) of the
    per-state RMSE, and the largest error of each block, over the window."""
    e = errors.copy()
    if "block" not in e:          # rows made elsewhere: CBERS-2's state names
        e["block"] = np.where(e["state"].isin(STATE[:3]), "attitude", "bias")
    g = e.groupby(["scenario", "variant", "run", "block"], sort=False)
    out = pd.DataFrame({"rmse": g["rmse"].apply(lambda r: float(np.sqrt(np.mean(r**2)))),
                        "max_error": g["max_error"].max()}).reset_index()
    return out


def error_table(ladder, block="attitude", value="rmse", base="ekf"):
    """Per scenario and variant: the median over runs of ``value`` for ``block``, and the
    paired ratio to ``base`` (median and 95 % bootstrap interval, on the runs both made)."""
    s = summary_errors(ladder.errors)
    s = s[s["block"] == block]
    rows = []
    for (scen, var), g in s.groupby(["scenario", "variant"], sort=False):
        ref = s[(s["scenario"] == scen) & (s["variant"] == base)].set_index("run")[value]
        mine = g.set_index("run")[value]
        common = mine.index.intersection(ref.index)
        boot = paired_bootstrap(mine[common], ref[common])
        rows.append(dict(scenario=scen, variant=var, median=float(mine.median()),
                         ratio=boot["median"], low=boot["low"], high=boot["high"],
                         runs=int(mine.notna().sum())))
    return pd.DataFrame(rows)


def nees_table(ladder, level=0.95):
    """Per scenario, variant and block: the time mean of the Monte Carlo average NEES over the
    window, its chi-square band for the runs made, and the share of steps inside it.

    The average at each step is over the runs (independent records), the band is
    :func:`ehf.runs.metrics.nees_band` for that many runs; the block's dof is its size.
    """
    rows = []
    for (scen, var, block), arr in ladder.nees.items():
        made = np.all(np.isfinite(arr), axis=1)
        if not made.any():
            continue
        dof = len(metrics.NEES_BLOCKS[block])
        avg = arr[made].mean(axis=0)
        lo, hi = metrics.nees_band(dof, int(made.sum()), level)
        rows.append(dict(scenario=scen, variant=var, block=block, dof=dof, runs=int(made.sum()),
                         mean_nees=float(avg.mean()), low=lo, high=hi,
                         share_in_band=float(np.mean((avg >= lo) & (avg <= hi)))))
    return pd.DataFrame(rows)


def energy_table(ladder):
    """Per scenario and variant: the median and largest J (each with the variant's own S_bar;
    the Kalman filters with both), 1/gamma, the share of runs below it and the share of
    runs the promise J < 1/gamma covers at all (``bound_applies``: none on CBERS-2, whose
    model is nonlinear; :func:`ehf.runs.scoring.bound_applies`)."""
    rows = []
    for (scen, var), g in ladder.runs.groupby(["scenario", "variant"], sort=False):
        S_list = [g["S_bar"].iloc[0]] if registry.is_hinf(g["filter"].iloc[0]) else list(S_BARS)
        for S in S_list:
            J = g[f"J_{S}"]
            bound = float(g["bound"].iloc[0])
            rows.append(dict(scenario=scen, variant=var, S_bar=S, median_J=float(J.median()),
                             max_J=float(J.max()), bound=bound,
                             share_below=float(np.mean(J < bound)) if np.isfinite(bound)
                             else np.nan,
                             nominal_share=float(g["nominal_share"].median()),
                             bound_applies=float(g["bound_applies"].mean())))
    return pd.DataFrame(rows)


def cost_table(ladder):
    """Median wall-clock microseconds per step of each variant (all scenarios)."""
    r = ladder.runs
    us = 1e6 * r["seconds"] / r["steps"]
    return us.groupby(r["variant"], sort=False).median().rename("us_per_step").to_frame()


# ----------------------------------------------------------------------------- Q sweep

def q_sweep(name, scales, n_runs=30, base_seed=BASE_SEED, engine=ENGINE, workers=None,
            compare=("ehf|attitude", "soehf|attitude"), ladder=None):
    """The EKF with its Q scaled, on the ladder's records of scenario ``name``.

    Returns one row per Q scale (and, from ``ladder``, one per H-infinity variant of
    ``compare``): the median over runs of the attitude and bias RMSE, and the median of
    ``J_attitude``. The question it answers: is an H-infinity filter at a feasible gamma
    more than an EKF with another Q?
    """
    scenario, options = scenarios([name])[name]
    engine = resolve_engine(engine)
    Q = options.matrices(scenario.dt)[1]
    rungs = [Variant(f"ekf Q x{s:g}", "ekf") for s in scales]

    def run_scale(scale, rung):
        part = run_scenario(name, scenario, options.replace(Q=scale * Q), n_runs, base_seed,
                            0, engine, workers, rungs=[rung])
        return part

    out = None
    for s, r in zip(scales, rungs):
        part = run_scale(s, r)
        out = part if out is None else out + part
    rows = []

    def add(part, var, label, scale):
        s = summary_errors(part.errors[part.errors["variant"] == var])
        runs = part.runs[part.runs["variant"] == var]
        rows.append(dict(rung=label, Q_scale=scale,
                         attitude_rmse=float(s[s.block == "attitude"]["rmse"].median()),
                         bias_rmse=float(s[s.block == "bias"]["rmse"].median()),
                         attitude_max=float(s[s.block == "attitude"]["max_error"].median()),
                         J_attitude=float(runs["J_attitude"].median())))

    for s, r in zip(scales, rungs):
        add(out, r.name, r.name, s)
    if ladder is not None:
        sub = Ladder(ladder.errors[ladder.errors.scenario == name],
                     ladder.runs[ladder.runs.scenario == name], {})
        if (sub.runs["variant"] == "ekf").any() and 1.0 not in scales:
            add(sub, "ekf", "ekf Q x1", 1.0)            # the ladder's EKF, same records
        for var in compare:
            if (sub.runs["variant"] == var).any():
                add(sub, var, var, 1.0)
    table = pd.DataFrame(rows)
    ekf = table["rung"].str.startswith("ekf")
    table = pd.concat([table[ekf].sort_values("Q_scale"), table[~ekf]], ignore_index=True)
    return table, out


def matched(sweep, rung):
    """The EKF Q scales whose median attitude and bias RMSE are both at most ``rung``'s."""
    ref = sweep[sweep["rung"] == rung].iloc[0]
    ekf = sweep[sweep["rung"].str.startswith("ekf")]
    ok = ekf[(ekf.attitude_rmse <= ref.attitude_rmse) & (ekf.bias_rmse <= ref.bias_rmse)]
    return list(ok["Q_scale"])


# ----------------------------------------------------------------------------- figures

def _color(variant):
    return registry.get(variant.split("|")[0]).color


def _marker(variant):
    return "s" if variant.endswith("|attitude") else "o"


def _rank(variant):
    """The H-infinity filter's place in :data:`ehf.filters.registry.HINF` (EHF 0, SOEHF 1,
    AEHF 2), None for a Kalman filter: where the H-infinity rungs' points or lines coincide
    (their J and RMSE agree to three digits), a lower rank is drawn larger, and first."""
    f = variant.split("|")[0]
    return registry.HINF.index(f) if f in registry.HINF else None


def _size(variant, largest=10.0, step=3.0, kalman=6.0):
    """Marker size (points) where the rungs' markers can coincide: the EHF's largest, each
    later H-infinity filter's ``step`` smaller, so that a smaller one sits inside a larger
    one and both show."""
    rank = _rank(variant)
    return kalman if rank is None else max(largest - step * rank, 3.0)


def _line(variant):
    """Colour, line style (the registry's) and width of a rung's horizontal line: the
    widest for the EHF, under the thinner SOEHF's, so that coincident lines both show."""
    f = variant.split("|")[0]
    rank = _rank(variant)
    lw = 1.2 if rank is None else max(3.2 - 1.4 * rank, 1.0)
    return dict(color=_color(variant), ls=registry.get(f).style["ls"], lw=lw,
                zorder=2 + (0 if rank is None else 0.1 * rank))


def figure_errors(table, value="median", title="attitude RMSE", unit="deg", log=True):
    """One panel per scenario of a table of :func:`error_table`: each variant's median with
    its paired ratio's interval scaled to it (a dot, a line)."""
    import matplotlib.pyplot as plt
    scen = list(dict.fromkeys(table["scenario"]))
    fig, ax = plt.subplots(1, 1, figsize=(9, 0.65 * len(scen) + 1.5), layout="constrained")
    var = list(dict.fromkeys(table["variant"]))
    for i, s in enumerate(scen):
        for j, v in enumerate(var):
            r = table[(table.scenario == s) & (table.variant == v)]
            if r.empty:
                continue
            r = r.iloc[0]
            y = i + (j - (len(var) - 1) / 2) * 0.12
            ref = r["median"] / r["ratio"] if r["ratio"] else np.nan
            ax.plot([ref * r["low"], ref * r["high"]], [y, y], color=_color(v), lw=1.5)
            ax.plot(r["median"], y, _marker(v), color=_color(v), ms=5,
                    label=v if i == 0 else None, mfc="white" if "|" in v else _color(v))
    ax.set_yticks(range(len(scen)), scen)
    ax.invert_yaxis()
    if log:
        ax.set_xscale("log")
    ax.set(xlabel=f"{title} [{unit}] (median over runs; line: 95 % paired bootstrap interval)",
           title=f"{title} per scenario, second half of each record")
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    return fig


def figure_nees(table, block="attitude"):
    """Mean NEES of each variant per scenario beside its chi-square 95 % band (log scale)."""
    import matplotlib.pyplot as plt
    t = table[table.block == block]
    scen = list(dict.fromkeys(t["scenario"]))
    var = list(dict.fromkeys(t["variant"]))
    fig, ax = plt.subplots(figsize=(9, 0.65 * len(scen) + 1.5), layout="constrained")
    for i, s in enumerate(scen):
        for j, v in enumerate(var):
            r = t[(t.scenario == s) & (t.variant == v)]
            if r.empty:
                continue
            r = r.iloc[0]
            y = i + (j - (len(var) - 1) / 2) * 0.12
            ax.plot([r["low"], r["high"]], [y, y], color="0.7", lw=3, solid_capstyle="butt")
            ax.plot(r["mean_nees"], y, _marker(v), color=_color(v), ms=5,
                    label=v if i == 0 else None, mfc="white" if "|" in v else _color(v))
    ax.set_yticks(range(len(scen)), scen)
    ax.invert_yaxis()
    ax.set_xscale("log")
    what = {"attitude": "the attitude", "bias": "the gyro biases", "all": "the whole state"}[block]
    ax.set(xlabel=f"mean NEES of {what} [-] (grey: chi-square 95 % band for the runs)",
           title=f"Is P honest? NEES of {what} ({len(metrics.NEES_BLOCKS[block])} dof)")
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    return fig


def figure_energy(table):
    """The H-infinity variants' energy ratio J (median and largest) against their bound 1/gamma.

    The rungs' J agree to about three digits, so their markers coincide: each filter has
    its size (:func:`_size`), the larger drawn first, and a smaller one shows inside it.
    """
    import matplotlib.pyplot as plt
    t = table[np.isfinite(table["bound"])]
    fig, ax = plt.subplots(figsize=(6.5, 5), layout="constrained")
    groups = sorted(t.groupby("variant", sort=False), key=lambda vg: _rank(vg[0]) or 0)
    for v, g in groups:
        size, z = _size(v) ** 2, 2 + 0.1 * (_rank(v) or 0)
        ax.scatter(g["bound"], g["max_J"], marker=_marker(v), s=size, color=_color(v),
                   edgecolor="white", lw=0.5, zorder=z, label=f"{v}: largest J")
        ax.scatter(g["bound"], g["median_J"], marker=_marker(v), s=size, facecolor="white",
                   edgecolor=_color(v), lw=1.2, zorder=z, label=f"{v}: median J")
    lim = [min(t["bound"].min(), t["median_J"].min()) / 2, max(t["bound"].max(), t["max_J"].max()) * 2]
    ax.plot(lim, lim, color="0.5", lw=1, ls="--", label="J = 1/γ")
    ax.set(xscale="log", yscale="log", xlabel="bound 1/γ [-]", ylabel="energy ratio J [-]",
           title="Eq. 6's promise: J below 1/γ (under the dashed line)")
    ax.legend(fontsize=7)
    return fig


def figure_q_sweep(sweep, title=""):
    """Attitude and bias RMSE of the EKF against its Q scale, with the H-infinity rungs as
    horizontal lines (:func:`_line`: coincident ones both show)."""
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    ekf = sweep[sweep["rung"].str.startswith("ekf")]
    for a, col, unit in ((ax[0], "attitude_rmse", "deg"), (ax[1], "bias_rmse", "deg/h")):
        a.plot(ekf["Q_scale"], ekf[col], "o-", color=registry.get("ekf").color, label="EKF, Q scaled",
               zorder=3)
        for _, r in sweep[~sweep["rung"].str.startswith("ekf")].iterrows():
            a.axhline(r[col], label=r["rung"], **_line(r["rung"]))
        a.set(xscale="log", xlabel="Q scale of the EKF [-]",
              ylabel=f"{col.replace('_', ' ')} [{unit}]", title=f"{title} {col.split('_')[0]}")
    ax[0].legend(fontsize=7)
    return fig


# ----------------------------------------------------------------------------- the answers

def _fmt(r):
    return f"{r['ratio']:.3g} [{r['low']:.3g}, {r['high']:.3g}]"


def better(ladder, variant, than, blocks=("attitude", "bias"), values=("rmse", "max_error"),
           margin=0.0):
    """Where ``variant`` beats ``than`` with a paired 95 % interval entirely below
    ``1 - margin``: rows of scenario, block, value and the ratio with its interval."""
    rows = []
    for block in blocks:
        for value in values:
            t = error_table(ladder, block, value, base=than)
            t = t[(t["variant"] == variant) & (t["high"] < 1.0 - margin)]
            rows += [dict(scenario=r.scenario, block=block, value=value, ratio=r.ratio,
                          low=r.low, high=r.high) for r in t.itertuples()]
    return pd.DataFrame(rows, columns=["scenario", "block", "value", "ratio", "low", "high"])


def soehf_verdict(ladder, margin=0.01):
    """Does the SOEHF (either S_bar) beat any other filter anywhere, by more than ``margin``?

    Returns the lines of the answer, each with its numbers.
    """
    lines = []
    others = [v for v in dict.fromkeys(ladder.runs["variant"]) if not v.startswith("soehf")]
    for soehf in [v for v in dict.fromkeys(ladder.runs["variant"]) if v.startswith("soehf")]:
        for other in others:
            b = better(ladder, soehf, other)
            big = b[b["high"] < 1.0 - margin]
            if big.empty:
                best = b["ratio"].min() if not b.empty else np.nan
                n_cells = 4 * ladder.runs.loc[ladder.runs.variant == other, "scenario"].nunique()
                lines.append(f"{soehf} vs {other}: never better by more than {margin:.0%} "
                             f"(significantly better in {len(b)} of {n_cells} scenario x block "
                             f"x score cells" + (f", by at most {100 * (1 - best):.2g} %)"
                                                 if len(b) else ")"))
            else:
                for r in big.itertuples():
                    lines.append(f"{soehf} vs {other}: better in {r.scenario}, {r.block} "
                                 f"{r.value}: ratio {r.ratio:.3g} [{r.low:.3g}, {r.high:.3g}]")
    ehf_pairs = [(f"soehf|{S}", f"ehf|{S}") for S in S_BARS]
    worst = 0.0
    for a_, b_ in ehf_pairs:
        for block in ("attitude", "bias"):
            t = error_table(ladder, block, "rmse", base=b_)
            t = t[t["variant"] == a_]
            if not t.empty:
                worst = max(worst, float(np.nanmax(np.abs(t["ratio"] - 1.0))))
    lines.append(f"SOEHF vs the first-order EHF at the same S_bar and gamma: median RMSE "
                 f"ratios within {100 * worst:.2g} % of 1 in every scenario")
    return lines


def mekf_verdict(ladder, margin=0.05):
    """Where the MEKF differs from the EKF by more than ``margin`` (paired intervals)."""
    lines = []
    for block in ("attitude", "bias"):
        for value in ("rmse", "max_error"):
            t = error_table(ladder, block, value, base="ekf")
            t = t[t["variant"] == "mekf"]
            for r in t.itertuples():
                if r.high < 1.0 - margin or r.low > 1.0 + margin:
                    word = "better" if r.high < 1 else "worse"
                    lines.append(f"{r.scenario}: MEKF {word}, {block} {value} "
                                 f"{r.median:.3g} vs EKF {r.median / r.ratio:.3g}: ratio "
                                 f"{r.ratio:.3g} [{r.low:.3g}, {r.high:.3g}]")
    return lines


def energy_verdict(ladder):
    """How far below 1/gamma the H-infinity filters' J stays, and whether the EKF's J (same
    weights, same records) is any larger."""
    t = energy_table(ladder)
    h = t[np.isfinite(t["bound"])]
    hinf = ladder.runs[np.isfinite(ladder.runs["bound"])]
    lines = [f"every H-infinity run: J < 1/gamma in {int((h['share_below'] == 1).sum())} of "
             f"{len(h)} scenario x variant cells; largest J x gamma = "
             f"{float((h['max_J'] / h['bound']).max()):.2g}",
             f"runs the promise J < 1/gamma covers (linear model, gamma at every step, the "
             f"condition held): {int(hinf['bound_applies'].sum())} of {len(hinf)}"]
    r = ladder.runs
    shares = []
    for (scen, var), g in r[np.isfinite(r["bound"])].groupby(["scenario", "variant"]):
        S = g["S_bar"].iloc[0]
        e = r[(r.scenario == scen) & (r.variant == "ekf")].set_index("run")[f"J_{S}"]
        mine = g.set_index("run")[f"J_{S}"]
        shares.append(float(np.mean(e.reindex(mine.index) <= mine)))
    lines.append(f"the EKF's J (same S_bar weights) is at most the H-infinity filter's on "
                 f"{np.mean(shares):.0%} of the paired runs")
    return lines


def nees_verdict(ladder, block="all"):
    """Per variant: the scenarios in which its mean NEES lies inside the chi-square band."""
    t = nees_table(ladder)
    t = t[t["block"] == block]
    lines = []
    for var, g in t.groupby("variant", sort=False):
        inside = g[(g["mean_nees"] >= g["low"]) & (g["mean_nees"] <= g["high"])]["scenario"]
        lines.append(f"{var}: mean NEES ({block}) inside its 95 % band in "
                     f"{len(inside)} of {len(g)} scenarios ({', '.join(inside) or 'none'}); "
                     f"range {g['mean_nees'].min():.3g}-{g['mean_nees'].max():.3g}")
    return lines


def q_verdict(sweep, rung):
    """Whether an EKF with a scaled Q matches or beats ``rung`` on attitude and bias RMSE."""
    scales = matched(sweep, rung)
    ref = sweep[sweep["rung"] == rung].iloc[0]
    base = sweep[sweep["rung"] == "ekf Q x1"]
    head = (f"{rung}: attitude {ref.attitude_rmse:.4g} deg, bias {ref.bias_rmse:.4g} deg/h")
    if base.empty:
        base_txt = ""
    else:
        b = base.iloc[0]
        base_txt = f"; EKF at Q x1: {b.attitude_rmse:.4g} deg, {b.bias_rmse:.4g} deg/h"
    if scales:
        best = sweep[(sweep["rung"].str.startswith("ekf")) & sweep["Q_scale"].isin(scales)]
        r = best.iloc[0]
        return (head + base_txt + f"; matched or beaten on both by the EKF at Q x "
                f"{', '.join(f'{s:g}' for s in scales)} (e.g. Q x{r.Q_scale:g}: "
                f"{r.attitude_rmse:.4g} deg, {r.bias_rmse:.4g} deg/h)")
    return head + base_txt + "; no swept Q scale matches it on both"
