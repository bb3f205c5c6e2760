"""Seeded Monte Carlo over simulated records: do the paper's claims hold?

Each run simulates a record with its own seed, so the sensor noise, the true attitude
offsets (the filters' initial attitude error) and the true gyro biases (their initial
bias error against the paper's x0) all differ. Every filter runs on every record with the
same options, and only the per-run metrics are kept, so memory does not grow with
record length.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ehf.filters import registry
from ehf.models.cbers2 import simulate as sim
from ehf.models.cbers2 import STATE    # policy_study: the CBERS-2 scenarios
from ehf.runs.options import ENGINE, Options, resolve_engine
from ehf.studies import plan
from ehf.studies.stats import paired_bootstrap


def run_seeds(n_runs, base_seed=1000):
    """The record seeds of a Monte Carlo: ``base_seed, base_seed + 1, ...``."""
    return [base_seed + i for i in range(n_runs)]


def _for_model(scenario, options, model):
    """``(scenario, options)`` of a study of ``model`` (None: the options' own): another
    model than CBERS-2 runs its simulator's own record (``"default"``)."""
    from ehf.runs.pipeline import as_options
    options = as_options(options, model)
    if options.model_name != "cbers2" and scenario is sim.DEFAULT:
        scenario = "default"
    return scenario, options


def _states(options):
    from ehf.models import catalog
    return catalog.get(options.model_name).state


def monte_carlo(n_runs=40, scenario=sim.DEFAULT, filters=registry.PAPER, options=Options(),
                base_seed=1000, duration=None, engine=ENGINE, workers=None, scheduler=None,
                store=None, model=None):
    """Run ``filters`` on ``n_runs`` simulated records.

    Parameters
    ----------
    n_runs : int
        Number of records (seeds ``base_seed ... base_seed + n_runs - 1``).
    scenario : ehf.models.cbers2.simulate.Scenario
        ``DEFAULT`` or ``STRESS`` (or your own); its seed is replaced per run. Another
        model's records are its simulator's own (:func:`ehf.models.catalog.simulator`).
    options : ehf.runs.options.Options
        The same for every run.
    model : str or model, optional
        The model (:mod:`ehf.models.catalog`; default the options', CBERS-2's).
    duration : float, optional
        Record length in s (default: the scenario's, one orbit).
    workers : int, optional
        Threads of the in-process run (default: one per core).
    scheduler : str, optional
        Run as a campaign (:mod:`ehf.studies.campaign`) on this Dask scheduler instead of on
        threads here: an address such as ``"tcp://127.0.0.1:8786"``, or ``"local"`` for a
        :class:`~distributed.LocalCluster` of ``workers`` processes started and stopped
        for the call. The numbers are the same, computed by the same :func:`score_record`.
    store : str or Path, optional
        With ``scheduler``: the campaign's result store, so that an interrupted call
        resumes where it stopped (default: a temporary one, removed after the call).

    Returns
    -------
    pandas.DataFrame
        One row per run, filter and state: ``run, seed, filter, state, rmse,
        mse_over_P, mean_P, feasible_share, nominal_share, energy_ratio, diverged``
        (``nominal_share``: share of steps that ran the nominal gamma; ``energy_ratio``:
        Eq. 6's J of the run, :func:`ehf.runs.scoring.energy_ratio`). RMSE and ``mse_over_P`` are over the
        second half of each record (:func:`ehf.runs.metrics.error_scores`); a run that
        stopped with a :class:`~ehf.filters.FilterError` has ``diverged = True`` and NaN
        metrics, so it is counted, never silently dropped.
    """
    if n_runs < 1:
        raise ValueError(f"n_runs must be >= 1, got {n_runs}")
    filters = registry.check(filters)
    engine = resolve_engine(engine)
    scenario, options = _for_model(scenario, options, model)
    seeds = run_seeds(n_runs, base_seed)
    spec = plan.Campaign(scenarios=(scenario,), filters=filters, seeds=tuple(seeds),
                         duration=duration, options=options, engine=engine)
    return plan.as_monte_carlo(campaign_rows(spec, scheduler, store, workers), seeds, filters,
                               _states(options))


def campaign_rows(spec, scheduler=None, store=None, workers=None):
    """The rows of the campaign ``spec`` (:class:`ehf.studies.plan.Campaign`): on threads here
    without a ``scheduler`` (:func:`ehf.studies.plan.run_here`), else as a Dask campaign
    (:func:`ehf.studies.campaign.collect`; ``"local"`` for a local cluster of ``workers``
    processes, resumable in ``store``). The same tasks and rows either way: each study
    below is written once, on these rows."""
    if scheduler is None:
        return plan.run_here(spec, workers)
    from ehf.studies import campaign
    return campaign.collect(spec, None if scheduler == "local" else scheduler, store,
                            workers=workers)


def summary(mc):
    """Mean RMSE per filter and state over the runs, with its standard error.

    Returns
    -------
    pandas.DataFrame
        Index ``filter``, columns ``(state, "mean")`` and ``(state, "sem")``; diverged
        runs are excluded and counted in ``diverged``.
    """
    states = list(dict.fromkeys(mc["state"]))          # the model's, in its order
    ok = mc[~mc["diverged"]]
    g = ok.groupby(["filter", "state"], sort=False)["rmse"]
    table = pd.DataFrame({"mean": g.mean(), "sem": g.sem()}).unstack("state")
    table = table.swaplevel(axis=1).reindex(columns=pd.MultiIndex.from_product(
        [states, ["mean", "sem"]]))
    table[("diverged", "")] = mc[mc["state"] == states[0]].groupby("filter", sort=False)["diverged"].sum()
    return table.reindex(list(dict.fromkeys(mc["filter"])))


def paired_ratio(mc, a="soehf", b="ekf", states=("eps_x", "eps_y", "eps_z")):
    """Per-run ratio ``rmse(a) / rmse(b)`` for each state, paired on the same records.

    Returns
    -------
    pandas.DataFrame
        One row per state: ``median`` ratio, ``share_a_better`` (share of runs with
        ratio < 1), ``n`` paired runs, and a 95 % bootstrap interval of the median
        (``low``, ``high``; 2000 resamples, seed 0).
    """
    rng = np.random.default_rng(0)          # one stream for every state, in turn
    rows = []
    for s in states:
        sub = mc[(mc["state"] == s) & ~mc["diverged"]]
        pa = sub[sub["filter"] == a].set_index("run")["rmse"]
        pb = sub[sub["filter"] == b].set_index("run")["rmse"]
        pa, pb = pa.align(pb, join="inner")
        r = paired_bootstrap(pa.to_numpy(), pb.to_numpy(), rng=rng)
        rows.append(dict(state=s, median=r["median"], low=r["low"], high=r["high"],
                         share_a_better=r["share_below_1"], n=r["n"]))
    return pd.DataFrame(rows).set_index("state")


def gamma_sweep(gammas, n_runs=10, scenario=sim.DEFAULT, filters=("ehf", "soehf"),
                options=Options(), base_seed=2000, duration=None, engine=ENGINE, workers=None,
                scheduler=None, store=None, model=None):
    """Monte Carlo at each ``gamma`` (the other options as given): mean RMSE, feasible
    share and divergences (of ``model``, as :func:`monte_carlo`).

    With ``scheduler`` (and optionally ``store``, see :func:`monte_carlo`) the whole sweep
    is one campaign on that Dask scheduler.

    Returns
    -------
    pandas.DataFrame
        One row per gamma, filter and state: ``gamma, filter, state, rmse`` (mean over
        the runs that did not diverge), ``feasible_share`` and ``nominal_share`` (means),
        ``diverged`` (count).
    """
    gammas = [float(g) for g in gammas]
    seeds = run_seeds(n_runs, base_seed)
    filters = registry.check(filters)
    scenario, options = _for_model(scenario, options, model)
    spec = plan.Campaign(scenarios=(scenario,), filters=filters, seeds=tuple(seeds),
                         gammas=tuple(gammas), duration=duration, options=options,
                         engine=engine)
    rows = campaign_rows(spec, scheduler, store, workers)
    out = []
    for g in gammas:
        mc = plan.as_monte_carlo(rows[rows["gamma"] == g], seeds, filters, _states(options))
        agg = mc.groupby(["filter", "state"], sort=False).agg(
            rmse=("rmse", "mean"), feasible_share=("feasible_share", "mean"),
            nominal_share=("nominal_share", "mean"), diverged=("diverged", "sum")).reset_index()
        agg.insert(0, "gamma", g)
        out.append(agg)
    return pd.concat(out, ignore_index=True)


def largest_feasible_gamma(sweep, filter="soehf"):
    """Largest swept gamma at which every run of ``filter`` kept Eq. 15 at every step and ran
    its nominal gamma at every step (an H-infinity filter in earnest, never bounded or
    replaced by an EKF step).

    Returns ``nan`` when no swept gamma qualifies.
    """
    rows = sweep[(sweep["filter"] == filter) & (sweep["state"] == sweep["state"].iloc[0])]
    honest = (rows["feasible_share"] == 1.0) & (rows["diverged"] == 0)
    if "nominal_share" in rows:
        honest &= rows["nominal_share"] == 1.0
    ok = rows[honest]
    return float(ok["gamma"].max()) if len(ok) else float("nan")


def verdict(paired, a="SOEHF", b="EKF", negligible=0.01):
    """A plain sentence on "a gives more precise gyro-bias estimates than b", with numbers.

    ``paired`` is :func:`paired_ratio`'s table. For each bias the claim *holds* when the
    95 % interval of the median RMSE ratio a/b lies below 1, *fails* when it lies above 1,
    and is *not supported* when it contains 1. A difference whose whole interval lies
    within ``1 +- negligible`` is reported as below that size, however significant.
    """
    parts = []
    for state, r in paired.iterrows():
        if not r["n"]:
            parts.append(f"{state}: no run finished")
            continue
        small = r["low"] >= 1 - negligible and r["high"] <= 1 + negligible
        size = f", but by less than {100 * negligible:g} %" if small else ""
        if r["high"] < 1:
            word = f"holds{size}"
        elif r["low"] > 1:
            word = f"fails ({a} worse){size}"
        else:
            word = "not supported (no significant difference)"
        parts.append(f"{state}: {word}; median RMSE ratio {a}/{b} = {r['median']:.4f} "
                     f"[95 % CI {r['low']:.4f}-{r['high']:.4f}], {a} better in "
                     f"{100 * r['share_a_better']:.0f} % of {int(r['n'])} runs")
    return "\n".join(parts)


def policy_study(policies=("bound", "ekf", "guard"), scenarios=("default", "stress"),
                 n_runs=30, filters=("ehf", "soehf"), options=Options(), base_seed=1000,
                 engine=ENGINE, workers=None, scheduler=None, store=None):
    """Which Eq. 15 policy lets the H-infinity filters finish, and how well they do.

    Every policy runs on the same seeded records of each scenario, beside the EKF: one
    campaign (:func:`campaign_rows`; on threads here, or on the Dask ``scheduler``, see
    :func:`monte_carlo`), the policies a grid axis. The EKF runs once per policy (it never
    uses the policy, so its numbers are the same).

    Parameters
    ----------
    policies : sequence of str
        Names of :data:`ehf.core.recursion.POLICIES` (``"raise"`` makes little sense here).
    scenarios : sequence of str
        Names of :data:`ehf.models.cbers2.simulate.SCENARIOS`.
    n_runs : int
        Records per scenario (seeds ``base_seed ...``).
    options : ehf.runs.options.Options
        Everything but the policy, the same for every run.

    Returns
    -------
    pandas.DataFrame
        One row per scenario, policy, filter and run: ``scenario, policy, filter, seed,
        completed`` (ran to the end) and ``bias_ratio``, the mean gyro-bias RMSE over the
        EKF's on the same record (NaN where the filter stopped).
    """
    biases = [STATE.index(s) for s in ("eps_x", "eps_y", "eps_z")]
    seeds = run_seeds(n_runs, base_seed)
    # The EKF never reads the policy: it runs once per policy, with the same numbers.
    spec = plan.Campaign(scenarios=tuple(scenarios), filters=("ekf", *filters),
                         seeds=tuple(seeds), duration=None, options=options, engine=engine,
                         grid=(("infeasible", tuple(policies)),))
    rows = campaign_rows(spec, scheduler, store, workers)
    failed = rows[rows["status"] == "failed"]
    if len(failed):
        raise RuntimeError(f"a run failed: {failed.iloc[0]['error']}")
    runs = rows.groupby(["scenario", "infeasible", "filter", "seed"], sort=False)
    bias = {key: g["rmse"].to_numpy()[biases].mean() for key, g in runs}
    ok = {key: (g["status"] == "ok").all() for key, g in runs}
    out = []
    for scenario in scenarios:
        for seed in seeds:
            ekf = bias[(scenario, policies[0], "ekf", seed)]
            for policy in policies:
                for name in filters:
                    key = (scenario, policy, name, seed)
                    out.append(dict(scenario=scenario, policy=policy, filter=name, seed=seed,
                                    completed=bool(ok[key]),
                                    bias_ratio=bias[key] / ekf if ok[key] else np.nan))
    return pd.DataFrame(out)


def policy_table(study):
    """:func:`policy_study` per scenario, policy and filter: runs completed (of all) and the
    median bias-RMSE ratio to the EKF over the completed runs."""
    g = study.groupby(["scenario", "policy", "filter"], sort=False)
    return pd.DataFrame({"completed": g["completed"].sum().astype(int),
                         "runs": g["completed"].size(),
                         "median_bias_ratio": g["bias_ratio"].median()})
