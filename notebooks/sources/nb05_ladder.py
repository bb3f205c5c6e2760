"""Cells of notebooks/05_ladder.ipynb (written and executed by notebooks/build.py)."""

from common import md, code, SETUP

NAME = "05_ladder.ipynb"

WALL_CLOCK = """# NBVAL_IGNORE_OUTPUT
# (wall-clock time per step: it depends on the machine and on what else runs on it)"""

CELLS = [
    md(r"""
# 5 · The ladder: the field's filters on one harness

The workbook has refuted the paper's conclusion on RMSE. Here the question is the one a reviewer asks next: compared with what a
practitioner would use, and judged by what an H∞ filter promises?

- **EKF**: the Euler-angle extended Kalman filter of the paper's Eqs. 16–17.
- **UKF**: an unscented Kalman filter on the same Euler-angle model (`ehf.filters.ukf`).
- **MEKF**: the multiplicative EKF (Lefferts, Markley & Shuster 1982; Markley & Crassidis 2014), the field's standard for spacecraft
  attitude. It keeps a quaternion and a three-component attitude error, and it models the DSS and IRES with the exact geometry
  (`ehf.filters.mekf`). It reports the same φ, θ, ψ and ε.
- **EHF and SOEHF** (`|identity`: the paper's S̄ = I; `|attitude`: S̄ weighting the attitude errors only) at half the whole-record
  γ limit of the scenario's first record (`ehf.runs.pipeline.gamma_limit`), so that Eq. 15 holds.
- **AEHF**, the a-posteriori (central) EHF (Hassibi, Sayed & Kailath 1999; `ehf.filters.registry`): the EHF's Riccati recursion
  (Eq. 12) with the gain P Hᵀ(H P Hᵀ + R)⁻¹ on the *filtered* estimate. For it, Eq. 15 at every step is exactly the condition of
  the H∞ promise on linear models (`tests/test_guarantee.py`), and its J is scored on the filtered estimate. The same two S̄ and
  half of its own whole-record γ limit.

**The records.** 30 seeded records per scenario (seeds 5000–5029), each 900 s of the orbit's sunlit pass (from 1300 s after the
ascending node; a sun sensor sees the sun long before the scored half, as printed below), scored over 450–900 s. They are short so
that the whole ladder runs in this notebook (`ehf.studies.ladder`'s docstring gives its CPU time). Every filter runs on every record; the UKF runs compiled, as the others do (`ehf.filters.ukf.compiled_loop`).

**The scenarios.** `default`; `stress` (2° initial errors, 15× the bias drift, a DSS outage, outliers, a DSS misalignment);
`large_yaw` (30° of true yaw; every filter is told its yaw is unknown, P0's yaw σ = 30°); `slew` (a 40° yaw slew over 5 minutes, at
500–800 s of the record, which the gyros see); and the five misspecified ones (`noise3x`, `heavy_tails`, `arw3x`, `bias_ramp`,
`misaligned`: `ehf.studies.ladder.MISSPECIFIED`).

**The scores.**
- RMSE and maximum error against truth, per block (attitude in deg, biases in deg/h).
- The paired ratio to the EKF on the same records: median, with a 95 % bootstrap interval.
- NEES against its χ² 95 % band: is each filter's P honest?
- The energy ratio J of Eq. 6 against 1/γ.
- The cost per step.
"""),
    SETUP,
    code("""
from ehf.apps import plots
from ehf.runs import metrics
from ehf.studies import ladder as L
from ehf.runs.options import Options
N = 30
lad = L.run(n_runs=N)
runs = lad.runs.groupby(["scenario", "variant"], sort=False).size().unstack("variant")
from ehf.models.cbers2 import simulate as sim
first = sim.simulate(L.window(sim.DEFAULT), seed=L.BASE_SEED)
first_sun = first.loc[first.dss1.notna() | first.dss2.notna(), "t"].iloc[0] - first.t.iloc[0]
print(f"records of {L.DURATION:.0f} s from {L.START:.0f} s into the orbit; a sun sensor first sees the sun {first_sun:.0f} s "
      f"into the first default record; runs per scenario and rung:")
runs.fillna(0).astype(int)
"""),
    code("""
gammas = lad.runs.drop_duplicates(["scenario", "variant"]).pivot(index="scenario", columns="variant", values="gamma")
print("gamma of each H-infinity rung (half the whole-record limit); share of steps that ran it, lowest over all runs:",
      float(lad.runs.loc[lad.runs.gamma > 0, "nominal_share"].min()))
gammas[[c for c in gammas.columns if "|" in c]].reindex(runs.index).map(lambda v: f"{v:.3g}")
"""),
    md(r"""
## 1. Errors against truth

Each table gives, per scenario, each rung's median over the runs, and its paired ratio to the EKF on the same records, with the
ratio's 95 % bootstrap interval. A ratio below 1 is better than the EKF.
"""),
    code("""
def view(table):
    t = table.copy()
    t["ratio to EKF [95 %]"] = [f"{r:.3g} [{lo:.3g}, {hi:.3g}]" for r, lo, hi in zip(t.ratio, t.low, t.high)]
    t["median"] = t["median"].map(lambda v: float(f"{v:.3g}"))
    return t.pivot(index="scenario", columns="variant", values=["median", "ratio to EKF [95 %]"]).reindex(
        index=list(dict.fromkeys(t.scenario)), columns=list(dict.fromkeys(t.variant)), level=1)

attitude = L.error_table(lad, "attitude")
view(attitude)["ratio to EKF [95 %]"]
"""),
    code("""
view(attitude)["median"]     # attitude RMSE, deg (RMS over phi, theta, psi)
"""),
    code("""
fig = L.figure_errors(attitude, title="attitude RMSE", unit="deg")
plots.add_footer(fig, f"ehf.studies.ladder: {N} records per scenario, {L.DURATION:.0f} s each, scored over the second half")
"""),
    code("""
def spread(table, unit):
    # What the figure shows, in numbers: how far the EKF's median moves between scenarios, and, per scenario,
    # each rung's paired median ratio to the EKF (the Kalman filters one by one, the H-infinity rungs' range per S_bar).
    ekf = table[table.variant == "ekf"].set_index("scenario")["median"]
    print(f"{table.variant.nunique()} rungs per scenario; the EKF's median runs from {ekf.min():.2g} to {ekf.max():.2g} {unit} "
          f"over the scenarios, a factor {ekf.max() / ekf.min():.3g}; ratios to the EKF:")
    t = table.pivot(index="scenario", columns="variant", values="ratio").reindex(runs.index)
    out = t[["ukf", "mekf"]].copy()
    for S in L.S_BARS:
        h = t[[c for c in t.columns if c.endswith(f"|{S}")]]
        out[f"H∞ |{S}: lowest"], out[f"H∞ |{S}: highest"] = h.min(axis=1), h.max(axis=1)
    return out.map(lambda v: float(f"{v:.4g}"))

spread(attitude, "deg")
"""),
    md(r"""
**What to notice:** in each scenario the rungs (their number is printed above) sit at the same RMSE, the rows offset vertically so
that each marker shows, except the MEKF, which is far to the left in `large_yaw` and `slew` and somewhat to the left on the stress
records (its column of the table). The scenarios move the EKF's RMSE by the printed factor; the rungs within a scenario do not. The H∞
rungs (open markers: circles S̄ = I, squares S̄ = attitude) sit on the EKF's column everywhere: their ratios hug 1, and the farthest
from it, the identity rungs in `slew`, are the markers slightly to the EKF's right.
"""),
    code("""
bias = L.error_table(lad, "bias")
view(bias)["ratio to EKF [95 %]"]
"""),
    code("""
view(bias)["median"]         # gyro-bias RMSE, deg/h (RMS over the three biases)
"""),
    code("""
worst = L.error_table(lad, "attitude", "max_error")
view(worst)["median"]        # largest attitude error in the scored window, deg (median over runs)
"""),
    code("""
fig = L.figure_errors(worst, title="largest attitude error", unit="deg")
plots.add_footer(fig, f"ehf.studies.ladder: {N} records per scenario, {L.DURATION:.0f} s each, scored over the second half")
"""),
    code("""
spread(worst, "deg")
"""),
    md(r"""
**What to notice:** the largest errors tell the same story as the RMSE. Robustness to a worst case, which is what γ is meant to buy,
would show here first; it does not: no H∞ rung has a smaller largest error than the EKF by a visible margin in any scenario (the
"lowest" columns). Only the MEKF's largest errors differ, by the factors in its column where the attitude is not small.
"""),
    md(r"""
## 2. Is each filter's P honest? NEES against its χ² band

At each step, the NEES is averaged over the runs, and its 95 % band is that of the mean of that many χ² values (`ehf.runs.metrics`). The
table gives the time mean of that average and the share of steps inside the band. The engines record the diagonal of P, so the
6-state NEES is the sum of the per-state ratios: its mean is still 6 for an honest P, but its band is approximate. For the H∞ filters
P is a bound-shaping matrix, not a covariance; the question is whether it describes their errors anyway.
"""),
    code("""
nees = L.nees_table(lad)
table = nees[nees.block == "all"].pivot(index="scenario", columns="variant", values="mean_nees")
print("band for 30 runs (6 dof):", [round(v, 2) for v in metrics.nees_band(6, 30)])
table.reindex(index=runs.index, columns=runs.columns).map(lambda v: f"{v:.3g}")
"""),
    code("""
fig = L.figure_nees(nees, "all")
plots.add_footer(fig, f"ehf.studies.ladder: {N} records per scenario; NEES from the diagonal of P")
"""),
    code("""
for line in L.nees_verdict(lad, "all") + L.nees_verdict(lad, "attitude") + L.nees_verdict(lad, "bias"):
    print(line)
"""),
    md(r"""
**What to notice:** where a rung's marker lies in the grey band its P describes its errors. Every rung is in the band on the default,
heavy-tailed and bias-ramp records and far to the right of it where the truth leaves the model (the printout lists, per rung, the
scenarios inside the band and the range of its NEES). The rungs of a scenario lie together, except the MEKF in `large_yaw` and
`slew`, where it alone stays in the band.
"""),
    md(r"""
## 3. The H∞ promise: the energy ratio J against 1/γ

J is Eq. 6's ratio for the predicted estimates: the error energy weighted by S̄, over the energy of the disturbances that the truth
implies (initial error weighted by P0⁻¹, process by Q⁻¹, measurement by R⁻¹). For a *linear* model, an H∞ filter promises that its
*worst-case* J stays below 1/γ while the a-priori condition holds at every step (notebook 0, section 3). Here the a-priori condition
does hold at every step of every run (the guard ran γ at every step: printed at the top), but the model is nonlinear, so no theorem
applies, and 30 random records are no worst-case test: a realised J says nothing about the worst one. The Kalman filters promise
nothing about J; they are scored with both weightings for comparison.
"""),
    code("""
energy = L.energy_table(lad)
energy["median_J"] = energy["median_J"].map(lambda v: float(f"{v:.3g}"))
energy["max_J"] = energy["max_J"].map(lambda v: float(f"{v:.3g}"))
energy["bound"] = energy["bound"].map(lambda v: float(f"{v:.4g}"))
energy[energy.scenario.isin(["default", "stress", "large_yaw", "slew"])].drop(columns="nominal_share")
"""),
    code("""
fig = L.figure_energy(L.energy_table(lad))
plots.add_footer(fig, f"ehf.studies.ladder: {N} records per scenario, J of the predicted estimates over each whole record")
"""),
    code("""
# How far apart the three H-infinity filters' J are (median and largest J, every scenario and S_bar), and where their gamma differs.
h = L.energy_table(lad)
h = h[np.isfinite(h["bound"])].assign(filter=lambda d: d["variant"].str.split("|").str[0])
J = h.pivot_table(index=["scenario", "S_bar"], columns="filter", values=["median_J", "max_J", "bound"])
for f in ("soehf", "aehf"):
    same = np.isclose(J["bound", f], J["bound", "ehf"], rtol=1e-6)
    apart = max(float((J[v, f][same] / J[v, "ehf"][same] - 1).abs().max()) for v in ("median_J", "max_J"))
    print(f"{f.upper()}'s J against the EHF's at the same γ: within {apart:.2%} ({same.sum()} of {len(same)} scenario x S̄ cells); "
          f"its own γ elsewhere: {', '.join(f'{s} ({S})' for s, S in J.index[~same]) or 'nowhere'}")
"""),
    md(r"""
**What to notice:** every marker lies orders of magnitude below the dashed line J = 1/γ (the largest J·γ is printed below). The three
H∞ filters' markers are drawn inside one another, the EHF's (red) largest, the SOEHF's (green) inside it and the AEHF's (brown)
smallest, because their J agree to within the shares printed above, far less than a marker's width on these log axes; the
second-order terms change nothing visible. Where the AEHF's own γ limit differs from the EHF's (printed above), its markers stand
slightly to the side.
"""),
    code("""
for line in L.energy_verdict(lad):
    print(line)
"""),
    md(r"""
**How to read these three lines.** The first is the valid point: the largest J·γ it prints is orders of magnitude below 1, so
the bound 1/γ is far above anything these records reach, and it says nothing about them. The second says why it could not: the
promise J < 1/γ covers no run here (`ehf.runs.scoring.bound_applies`), because the model is nonlinear, whatever Eq. 15 and the
a-priori condition did. The third is *not* evidence against the H∞ filters.
An H∞ filter bounds the worst case of J, not its value on a given record, and on records with near-Gaussian noise the Kalman filter is
expected to have the lower realised J: notebook 0's first figure shows it on a scalar model, where the H∞ filters' J under Gaussian
noise is above the Kalman filter's at every γ. A worst-case test would need the worst disturbance, which only a linear model lets us
compute (`ehf.studies.guarantee`).
"""),
    md("## 4. Cost per step"),
    code(WALL_CLOCK + """
L.cost_table(lad).round(1)     # microseconds per step, median over all runs (compiled engine, every filter)
"""),
    md(r"""
## 5. An H∞ filter at a feasible γ, or an EKF with another Q?

At a feasible γ, Eq. 12 removes information: it inflates P, which an EKF can also do with a larger Q. Here the EKF's Q is scaled on the
same 30 records of three scenarios where robustness should matter. The question is whether some Q matches or beats the H∞ filters on
both attitude and bias RMSE. The rungs compared are those with S̄ = attitude; the identity rungs' bias errors are worse than the EKF's
in most scenarios above.
"""),
    code("""
sweeps = {}
for name in ("stress", "arw3x", "noise3x"):
    sweeps[name], _ = L.q_sweep(name, [0.3, 3.0, 10.0], n_runs=N, ladder=lad)
pd.concat(sweeps, names=["scenario"]).droplevel(1).set_index("rung", append=True).map(lambda v: float(f"{v:.4g}"))
"""),
    code("""
fig = L.figure_q_sweep(sweeps["arw3x"], title="arw3x:")
plots.add_footer(fig, f"ehf.studies.ladder.q_sweep: {N} records, medians over runs")
"""),
    code("""
for name, sweep in sweeps.items():
    for rung in ("ehf|attitude", "soehf|attitude"):
        print(f"{name}: " + L.q_verdict(sweep, rung))
"""),
    code("""
for name, sweep in sweeps.items():
    one = sweep[sweep["rung"] == "ekf Q x1"].iloc[0]
    rows = sweep[sweep["rung"].isin(["ehf|attitude", "soehf|attitude"])]
    print(f"{name}, against the EKF at Q x1: " + "; ".join(
        f"{r.rung} attitude {r.attitude_rmse / one.attitude_rmse - 1:+.2%}, bias {r.bias_rmse / one.bias_rmse - 1:+.2%}"
        for r in rows.itertuples()))
"""),
    md(r"""
**What to notice:** in `arw3x` the EHF's line (red, wide, dashed) and the SOEHF's (green, dotted, on top of it) lie on each other and
on the EKF's point at Q × 1: at half the γ limit the H∞ rungs are the EKF, to the shares printed last. The EKF with a larger Q lies
below both lines in both panels: it lowers the attitude and the bias RMSE at once, which γ did not. The printouts say what the other
two scenarios show: in `noise3x` a smaller Q beats the H∞ rungs on both; on the stress record no swept Q does, but the H∞ rungs'
margin over the EKF at Q × 1 is the small one printed last.
"""),
    md("## 6. The answers"),
    md("**Does the SOEHF beat any filter anywhere?** The printout counts, for each pair, the scenario × block × score cells where the "
       "SOEHF's paired interval lies entirely below 1, and how much better it is there:"),
    code("""
for line in L.soehf_verdict(lad, margin=0.01):
    print(line)
"""),
    md("**Where does the MEKF's freedom from small angles matter?** Every cell where the MEKF differs from the EKF by more than 5 % "
       "(paired interval outside 0.95–1.05):"),
    code("""
for line in L.mekf_verdict(lad, margin=0.05):
    print(line)
"""),
    md("**Does the a-posteriori gain change anything here?** The AEHF against the EHF at the same S̄, paired over the same records "
       "(median RMSE ratio over the scenarios, smallest and largest):"),
    code("""
for S in L.S_BARS:
    for block in ("attitude", "bias"):
        t = L.error_table(lad, block, "rmse", base=f"ehf|{S}")
        r = t[t["variant"] == f"aehf|{S}"]
        print(f"aehf|{S} vs ehf|{S}, {block} rmse: median ratio {r['ratio'].min():.4g} to {r['ratio'].max():.4g} "
              f"over {len(r)} scenarios")
"""),
    md("**The numbers the answers read** that the printouts above do not give, computed from the same runs:"),
    code("""
# The numbers the answers below read that the printouts above do not give, each computed here from the ladder and the sweeps.
every = pd.concat([L.error_table(lad, b, v).assign(block=b, value=v)
                   for b in ("attitude", "bias") for v in ("rmse", "max_error")], ignore_index=True)
euler = [v for v in runs.columns if v != "mekf"]             # every rung on the Euler-angle model
h = every[every.variant.str.endswith("|attitude")]
print(f"H∞ rungs |attitude against the EKF: median paired ratios {h.ratio.min():.4g} to {h.ratio.max():.4g} "
      f"(every scenario, block and score)")
h = every[every.variant.str.endswith("|identity") & (every.block == "bias") & (every.value == "rmse")]
worse, top = h[h.low > 1], h.loc[h.ratio.idxmax()]
print(f"H∞ rungs |identity against the EKF, bias RMSE: significantly worse in {worse.scenario.nunique()} of "
      f"{h.scenario.nunique()} scenarios; the largest median ratio {top.ratio:.3g}, in {top.scenario}")
cells = alone = 0              # cells where a SOEHF rung beats a filter by more than 1 %, and where the EKF does not too
for soehf in [v for v in runs.columns if v.startswith("soehf")]:
    for other in [v for v in runs.columns if not v.startswith("soehf") and v != "ekf"]:
        won = L.better(lad, soehf, other, margin=0.01)
        ekf_won = L.better(lad, "ekf", other, margin=0.01)
        cells += len(won)
        alone += len(won.merge(ekf_won, on=["scenario", "block", "value"], how="left", indicator=True)
                     .query("_merge == 'left_only'"))
print(f"cells where a SOEHF rung beats another filter by more than 1 %: {cells}; of them, cells where the EKF does not "
      f"beat that filter by more than 1 % as well: {alone}")
st = sweeps["stress"]
one = st[st.rung == "ekf Q x1"].iloc[0]
print("stress, the EKF's other Q scales against Q x1: " + "; ".join(
    f"x{r.Q_scale:g} attitude {r.attitude_rmse / one.attitude_rmse - 1:+.2%}, bias {r.bias_rmse / one.bias_rmse - 1:+.2%}"
    for r in st.itertuples() if r.rung.startswith("ekf") and r.Q_scale != 1))
largest = every[(every.block == "attitude") & (every.value == "max_error")].pivot(
    index="scenario", columns="variant", values="median")
whole = nees[nees.block == "all"].pivot(index="scenario", columns="variant", values="mean_nees")
for s in ("large_yaw", "slew"):
    print(f"{s}: median largest attitude error {largest.loc[s, euler].min():.3g} to {largest.loc[s, euler].max():.3g} deg "
          f"for the Euler-angle rungs, {largest.loc[s, 'mekf']:.3g} deg for the MEKF (the EKF's on the default records: "
          f"{largest.loc['default', 'ekf']:.3g} deg); mean NEES {whole.loc[s, euler].min():.3g} to "
          f"{whole.loc[s, euler].max():.3g} against the MEKF's {whole.loc[s, 'mekf']:.3g}")
near = every[(every.variant == "mekf") & every.scenario.isin(["default", *L.MISSPECIFIED])]
print(f"MEKF against the EKF near zero attitude (default and the misspecified scenarios): median paired ratios "
      f"{near.ratio.min():.4g} to {near.ratio.max():.4g} (every block and score)")
"""),
    md(r"""
**In words** (every result quoted here is printed above; the only numbers typed are definitions):

- **The SOEHF beats no filter by more than 1 % that the EKF does not beat as well** (the count in the cell above).
  - At half the γ limit the H∞ filters stay near the EKF. With S̄ = attitude, every paired ratio to the EKF lies in the narrow
    range printed first in the cell above, on both sides of 1. With S̄ = I their bias errors are significantly *worse* than the
    EKF's in most scenarios (the second line of the cell above gives the count and the worst scenario).
  - The SOEHF beats the MEKF's gyro biases on the stress record, but the EKF does too: that is where the MEKF is worse than the
    EKF (the MEKF printout).
  - The second-order terms change nothing measurable: the SOEHF and the first-order EHF agree to the share printed at the end of
    the SOEHF verdict.
  - Where the MEKF wins (large initial error, slew, the stress record's attitude), no H∞ rung comes near it. They share the EKF's
    small-angle model and its failure.
- **The a-posteriori EHF is the EHF here**, to the ratios printed above: at these small γ both gains stay close to the Kalman
  gain. Its advantage is the theorem (Eq. 15 suffices, on linear models, for its filtered estimate), not these records.
- **The H∞ bound is vacuous here.** Every run's J is below 1/γ, and the energy verdict's largest J·γ says by how much: a γ at
  which these filters run at every step is so small that the bound says nothing about these records. It is not a theorem
  either: the a-priori condition held at every step, but the EHF and SOEHF are nonlinear filters, for which no theorem bounds
  J, and 30 random records are no worst-case test. That the EKF's realised J is often the smaller is what a Kalman
  filter does on near-Gaussian records, and no evidence either way about the H∞ filters' worst case.
- **An H∞ filter at a feasible γ is no more than an EKF with another Q.**
  - Where Q is wrong (`arw3x`: gyro noise 3× the assumed), the H∞ filters are the EKF, and a larger Q beats them on both attitude
    and bias RMSE.
  - Where R is wrong (`noise3x`), a smaller Q beats them on both.
  - On the stress record no swept Q beats them on both. But their margin over the EKF at Q × 1 is small in both (printed under
    the sweep), and much smaller in bias than what Q × 3 buys there for a small loss in attitude (both printed in the cell above).
- **The MEKF matters where the attitude is not small.**
  - From 30° of initial yaw, every Euler-angle filter (EKF, UKF, EHF, SOEHF, AEHF alike) still has large attitude errors in the scored
    half, long after the DSS have come into view: their Eq. 17 is a first-order sun vector, and 30° is not small. The MEKF's
    largest errors are those of the EKF on the default records, the noise level (the cell above).
  - Through a 40° slew the same happens (the slew line of the cell above).
  - On the stress record's 2° offsets, the MEKF's attitude errors are smaller than the EKF's, but its gyro-bias errors are larger.
  - Near zero attitude (the default and the misspecified scenarios) it is the EKF, to the narrow range printed in the cell above.
  - The UKF does not help. It carries the same small-angle model, and with α = 10⁻³ its sigma points see the same linearisation.
- **P is honest only where the model is.**
  - Every Kalman filter's NEES lies in its band on the default, the heavy-tailed and the bias-ramp records.
  - Where the truth leaves the model (3× noise, 3× gyro noise, the misalignment, the stress record), every filter's P is
    overconfident, by similar factors.
  - The MEKF's P stays honest through the large yaw and the slew, where the Euler-angle filters' NEES is far above its band (the
    cell above).
"""),
]
