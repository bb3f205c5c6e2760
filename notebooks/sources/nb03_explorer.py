"""Cells of notebooks/03_explorer.ipynb (written and executed by notebooks/build.py)."""

from common import md, code, SETUP, CHAOTIC

NAME = "03_explorer.ipynb"

CELLS = [
    md(r"""
# 3 · Explorer: γ, η and ξ, and where in the orbit Eq. 15 fails

The controls:
- **γ slider:** the performance parameter. Its unit is the inverse square of the state's:
  (deg)⁻² on the angles and (deg/h)⁻² on the biases with S̄ = I, since Eq. 15 compares γS̄ with P⁻¹.
- **η and ξ sliders:** the second-order filter's Eqs. 13–14 (section 3 below says what they change).
- **Record:** the default or the stress record.
- **Filters:** which filters to run.
- **View:** the true errors with ±3√P bands, or the estimates with the truth.
- **S̄ weighting:** `identity` (the paper), `attitude` (diag(1, 1, 1, 0, 0, 0)) or `si` (errors in rad and rad/s).

Releasing a slider re-runs the chosen filters on the whole record and redraws. The six panels show the
true errors; their scale comes from the truth and the EKF, and a filter that runs off it is named in the
panel. The bottom panel is the **feasibility atlas** (section 2). Below the figure are the RMSE table,
whether Eq. 15 held at every step, at how many steps the filters ran the slider's γ, the largest γ for
which Eq. 15 holds at every step of a whole run on this record (`ehf.gamma_limit`, by bisection over
whole runs), Eq. 6's energy ratio J with whether any theorem bounds it, and the time the update took. `python -m ehf explore` serves the same explorer as a web page,
without JupyterLab.

Try this: start from the paper's γ = 1/3, then slide γ down until Eq. 15 holds everywhere, and watch the H∞
estimates approach the EKF's.
"""),
    SETUP,
    code("""
# NBVAL_IGNORE_OUTPUT
# (a widget view: not comparable as text, and its readout includes wall-clock times)
from ehf.apps.explorer import Explorer
explorer = Explorer()
explorer.widget
"""),
    md("""
Without a kernel (on a repository page, say) the widget above is not drawn. This is its figure as the
notebook left it, at the paper's γ = 1/3:
"""),
    code("""
from IPython.display import Image
Image(explorer.image.value)
"""),
    md("""
**What to notice.** In the six panels the EKF (solid blue) stays inside its ±3√P band; the H∞ filters run
off scale (the notes in each panel say how far). In the atlas, the per-step limit sits on the slider's γ
until the sun sensors first see the sun (section 2 prints when): the Eq. 15 policy keeps the filter just feasible there by taking EKF steps.

## 1. The readout, driven from code

What the readout says at the paper's parameters, and after moving γ. The last two columns are Eq. 6's energy ratio J of
the predicted estimates and whether the promise J < 1/γ covers the run at all (`ehf.runs.scoring.bound_applies`: a linear
model, γ at every step, the a-priori condition held). On CBERS-2's nonlinear model it never does, at any γ (notebook 0,
section 3), so the readout prints no bound beside J.
"""),
    code(CHAOTIC + """
def status(ex):
    rows = {f: {"Eq. 15 held (share)": round(v["feasible_share"], 4),
                "ran γ (share)": round(v["nominal_share"], 4),
                "Eq. 6's J": float(f"{v['energy_ratio']:.3g}"),
                "J < 1/γ covered": "yes" if v["bound_applies"] else "no"}
            for f, v in ex.eq15_summary().items()}
    print(f"largest γ for which Eq. 15 holds at every step of a whole EHF run: {ex.gamma_limit():.3g}")
    return pd.DataFrame(rows).T
status(explorer)
"""),
    code("""
shares = [v["nominal_share"] for v in explorer.eq15_summary().values()]
print(f"At γ = 1/3 the H∞ filters ran γ at {100 * max(shares):.0f} % of the steps or fewer "
      f"(fewer than a quarter: {max(shares) < 0.25}).")
"""),
    code("""
explorer.gamma.value = 1e-3
status(explorer)
"""),
    code("""
from ehf.runs.metrics import rmse_table
rmse_table(explorer.metrics).map(lambda v: float(f"{v:.4g}"))
"""),
    md(r"""
## 2. Why Eq. 15 fails: the atlas

The atlas draws, for each H∞ filter, the largest γ each step would allow given that run's P (log axis),
the slider's γ (black) and each filter's whole-record limit (dashed). The shaded spans are the minutes in
which a sun sensor sees the sun (the next cell prints them, read from the record). Before and
after them only the Earth sensors measure, and they measure roll and pitch.

They do see yaw, indirectly: the roll rate contains ω₀ sin ψ, the orbit rate turned by yaw. What they cannot
see is one *combination*: a yaw error δψ together with a roll-axis gyro-bias error δεx = 3600 ω₀ δψ (deg/h)
leaves the roll rate unchanged. Eq. 12 in information form: each step adds HᵀR⁻¹H and removes γS̄. In that
direction almost nothing is added, so the information there, which is the per-step limit, falls by about γ
every step, and Eq. 15 fails when it is used up. The next cell finds the direction along the EKF run: the
eigenvector of the smallest eigenvalue of P⁻¹ + HᵀR⁻¹H (notebook 0, section 8, shows the same). It then
predicts the whole-record limit: the information the filter starts with in that direction, 1/P₀ =
1/0.5² = 4, spread over the steps before the sun first shows.
"""),
    code("""
import numpy as np
from ehf import data
from ehf.runs import pipeline
from ehf.apps.explorer import sun_windows
from ehf.runs.options import Options

from ehf.apps import teaching as T
from ehf.models.cbers2 import OMEGA0
record = explorer.records["default"]
windows = sun_windows(record)
print("sun windows (min from the record's start):",
      "; ".join(f"{n.upper()} " + ", ".join(f"{a:.1f} to {b:.1f}" for a, b in spans) for n, spans in windows.items()))
weak = T.weakest_direction(record, Options(), [0, 500, 1500, 2800])
print("(at step 0 the four unmeasured directions share the eigenvalue 1/P₀ = 4: that eigenvector is arbitrary)")
for k, row in weak.iterrows():
    print(f"step {k:4d} ({row.minutes:4.1f} min): smallest eigenvalue {row.min_eig:.3f}, eigenvector ψ {row.psi:+.2f}, "
          f"εx {row.eps_x:+.2f}, εz {row.eps_z:+.2f} (others below {weak.loc[k, ['phi', 'theta', 'eps_y']].abs().max():.1g}); "
          f"yaw's own P {row.P_psi:.3g} deg²")
print(f"δψ = δεx / (3600 ω₀) gives the direction ψ {1 / np.hypot(1, 3600 * OMEGA0):.2f}, εx {3600 * OMEGA0 / np.hypot(1, 3600 * OMEGA0):.2f}")
minutes = (record["t"] - record["t"].iloc[0]).to_numpy() / 60
first_sun = min(a for spans in windows.values() for a, _ in spans)
last_sun = max(b for spans in windows.values() for _, b in spans)
steps = int(np.searchsorted(minutes, first_sun))          # steps before a sun sensor sees the sun
limit_at_start = explorer.results["ehf"].gamma_max[0]     # the run's largest feasible γ at step 0
predicted = limit_at_start / steps
limit = pipeline.gamma_limit(record, "ehf", Options())
k = np.arange(10, steps - 10)
drain = -np.polyfit(k, explorer.results["ehf"].gamma_max[k], 1)[0]
print(f"steps before the sun is seen: {steps}; largest feasible γ at the first step: {limit_at_start:.3g}")
print(f"at γ = 1e-3 the per-step limit falls by {drain / 1e-3:.2f} γ per step in that span; after the sun windows "
      f"it is {explorer.results['ehf'].gamma_max[np.searchsorted(minutes, last_sun):].min():.3g} or more")
print(f"predicted whole-record limit {limit_at_start:.3g} / {steps} = {predicted:.4g}; "
      f"bisection over whole runs: {limit:.4g} (ratio {predicted / limit:.2f})")
"""),
    md("""
**What to notice.** The direction that drains is mostly the roll-axis bias, with a smaller weight on yaw,
as δψ = δεx / (3600 ω₀) predicts (at step 500 the yaw-axis bias εz is still mixed in; by step 1500 it
has mostly left); yaw's own P has fallen by step 500 to the fraction of its start printed above. That direction
starts with 1/P₀ = 4, like every other (P₀ = 0.5² in every state), and keeps nearly all of it until the sun is
seen, so the prediction from one number (the starting information) and one count (the steps before the sun
is seen) agrees with the bisection over whole runs. The paper's γ = 1/3 would use up that starting
information in a dozen steps. After the sun sensors have seen the sun the information is far larger (the per-step limit after
the windows, printed above), and no γ near the limit uses it up before the record ends. A longer eclipse of the sun sensors
would lower the limit in proportion; a record that starts with the sun in view would raise it.

## 3. What η and ξ change

η is the forgetting factor of Eq. 14 (P̄, the second-order error term) and ξ the regularisation of
Eq. 13 (the multiplier λ). At a feasible γ, here is the largest relative change they make in the SOEHF's
RMSE, and how many measurements its innovation gate rejected:
"""),
    code("""
def soehf_run(**changes):
    _, metrics, results = pipeline.compare(record, ("soehf",), Options(gamma=1e-3, **changes))
    return rmse_table(metrics).loc["soehf"], int(metrics["rejected"].iloc[0])

base, _ = soehf_run()
rows = {}
for name, value in (("eta", 0.05), ("eta", 1.0), ("xi", 100.0), ("xi", 0.02), ("xi", 0.01)):
    rmse, rejected = soehf_run(**{name: value})
    rows[f"{name} = {value:g}"] = {"largest relative RMSE change": f"{(rmse / base - 1).abs().max():.1g}",
                                   "measurements rejected": rejected}
pd.DataFrame(rows).T.astype({"measurements rejected": int})
"""),
    md("""
**What to notice.** Over the η slider's whole range, and for ξ from 0.02 up, the SOEHF changes by less than
the readout's four digits: λ stays small, so the second-order terms it carries into P̄ are negligible next
to P. That is why those sliders seem to do nothing. Below ξ ≈ 0.02 the regularisation no longer holds λ
down: the estimate is pushed off, its innovations fail the gate, it stops using the measurements and loses
lock.
"""),
    code("""
# NBVAL_IGNORE_OUTPUT
# (the wall-clock time of the last update differs on every run)
print(f"last update took {explorer.last_seconds:.2f} s (filters {explorer.run_seconds:.2f} s, "
      f"drawing {explorer.draw_seconds:.2f} s)")
"""),
    code("""
explorer.gamma.value = 1 / 3   # back to the paper's value for the reader
"""),
]
