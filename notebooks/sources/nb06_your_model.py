"""Cells of notebooks/06_your_model.ipynb (written and executed by notebooks/build.py)."""

from common import md, code, SETUP

NAME = "06_your_model.ipynb"

CELLS = [
    md(r"""
# 6 · Your own model: a falling body tracked by radar

The filters of this workbook are not tied to CBERS-2. A model declared in sympy (its states with units, its dynamics, its
measurements with their noise) is differentiated by the package, written out as plain Python and compiled for every filter.
This notebook declares a model of its own, shows what the package derived from it, simulates a record, runs the filters
on it and reads the results.

The model is the classic test problem of Athans, Wishner and Bertolini (IEEE Trans. Automatic Control, 1968), built to
compare the EKF with second-order filters: a body falls into the atmosphere at high speed, and a radar that stands off to one
side measures its range. The state is

- $h$, the altitude (km),
- $v$, the downward speed (km/s),
- $\beta$, a ballistic parameter (1/km): how strongly the air brakes this body, unknown and constant,

with dynamics and measurement

$$\dot h = -v, \qquad \dot v = g - \beta\, e^{-h/H_s} v^2, \qquad \dot\beta = 0, \qquad
r = \sqrt{M^2 + (h - a)^2},$$

where $H_s$ is the atmosphere's scale height and the radar stands $M$ away horizontally at altitude $a$. Both the drag and
the range are curved in the state, so the Hessians are not zero. A Kalman-filter reader knows all of this already; what
is new is what the H∞ filters (Eqs. 10–15 of the paper) make of it.
"""),
    SETUP,
    md(r"""
## 1 · The declaration

One call to `declare.model`: each state with its unit, its initial 1-σ (`sigma0`, the default $P_0$), its random-walk
density (`walk`, the default $Q = \text{walk}^2\,\Delta t$) and its default initial estimate `x0`; the constants with
their units; the continuous dynamics (`rate=`, which the package discretises as one explicit Euler step
$x + \Delta t\,\dot x$ per sample); and each measurement with its unit, its noise and the range of values a record
may hold. It is wrapped in a function only because section 8 declares it again with another process noise.
"""),
    code("""
import sympy as sp
import ehf
import ehf.data
from ehf.models import catalog, declare

alt, vel, beta = sp.symbols("alt vel beta", real=True)            # the state
g, H_s, M, a = sp.symbols("g H_s M a", real=True)                 # the constants
G, SCALE_HEIGHT, RADAR_M, RADAR_A = 9.81e-3, 6.0, 30.0, 30.0      # km/s^2, km, km, km
RANGE_SIGMA = 0.03                                                # km: 30 m of radar noise


def falling_body(name="falling_body", alt_walk=1e-3, speed_walk=1e-3, beta_walk=1e-2):
    return declare.model(
        name,
        states=[declare.State(alt, "km", sigma0=0.3, walk=alt_walk, label="altitude", x0=90.3),
                declare.State(vel, "km/s", sigma0=0.6, walk=speed_walk, label="speed", x0=6.2),
                declare.State(beta, "1/km", sigma0=3.0, walk=beta_walk,
                              label="ballistic parameter", x0=1.0)],
        constants=[declare.Constant(g, G, "km/s^2"), declare.Constant(H_s, SCALE_HEIGHT, "km"),
                   declare.Constant(M, RADAR_M, "km"), declare.Constant(a, RADAR_A, "km")],
        rate=[-vel,                                     # dh/dt
              g - beta * sp.exp(-alt / H_s) * vel**2,   # dv/dt: gravity minus drag
              0],                                       # dbeta/dt: a constant to estimate
        measurements=[declare.Measurement("range", sp.sqrt(M**2 + (alt - a)**2), "km",
                                          sigma=RANGE_SIGMA, range=(0.0, 200.0))],
        doc="A body falling into the atmosphere, tracked by a radar's range "
            "(Athans, Wishner and Bertolini 1968).")


body = falling_body()
print(f"{body.name}: n = {body.n} states {body.state} in {body.state_units}, "
      f"m = {body.m} measurement {body.measurements}; linear: {body.linear}")
print("default initial estimate x0:", body.x0)
"""),
    md(r"""
## 2 · What the package derived

`body.expressions()` returns the sympy expressions the generated code was written from: the discrete map $f$ (the Euler
step), its Jacobian $F = \partial f/\partial x$, the measurement $h$, its Jacobian $H$, and one Hessian
$\partial^2 f_i/\partial x^2$, $\partial^2 h_j/\partial x^2$ per component. `declare.dt` is the sample interval
$\Delta t$.
"""),
    code("""
ex = body.expressions()
print("f =");  display(ex["f"])
print("F = df/dx =");  display(ex["F"])
print("H = dh/dx =");  display(ex["H"])
"""),
    code("""
labels = dict(zip(body.state, body.labels))
for kind, names in (("f_hessians", body.state), ("h_hessians", body.measurements)):
    for name, hess in zip(names, ex[kind]):
        nonzero = sum(e != 0 for e in hess)
        print(f"d2{kind[0]}/dx2 of {name}: {nonzero} of {hess.rows * hess.cols} entries non-zero")
print("d2f/dx2 of vel ="); display(ex["f_hessians"][1])
print("d2h/dx2 of range (simplified) ="); display(sp.simplify(ex["h_hessians"][0]))
"""),
    md(r"""
**What to notice:** the Hessians are sparse (the counts are printed above). Only the speed's dynamics are curved, through
the drag term, which couples all three states; the altitude is a straight line in $v$ and $\beta$ is constant, so their
Hessians are zero. The range is curved in the altitude alone: its Hessian has one entry, $M^2/r^3$. $H$ itself is
$(h - a)/r$, which vanishes when the body passes the radar's altitude: at that moment one range measurement says nothing
about the altitude to first order, and only the curvature does. That is where Athans et al. expected second-order filters
to help (section 7 measures whether they do here).

The derived functions are plain Python in a module the package wrote into its cache (the file name carries a digest of
the declaration: a changed declaration is derived again, an unchanged one is reused). This is its text, without the
digest line; the numba engine compiles the filters' record loop around these functions:
"""),
    code("""
print("generated file:", body.source.name.startswith(f"{body.name}-"), "(named after the model and its digest)")
print("\\n".join(line for line in body.source.read_text().splitlines() if not line.startswith("DIGEST")))
"""),
    md(r"""
The functions take 1-D arrays. At the default initial estimate and a 0.1 s step (no inputs, no signals: empty lists):
"""),
    code("""
x0 = np.array(body.x0)
print("F(x0) =")
display(pd.DataFrame(body.F(x0, [], 0.1), index=body.state, columns=body.state).map(lambda v: f"{v:.3g}"))
print("H(x0) =", body.H(x0, []).round(4), "  d2h/dh2 at x0:", f"{body.h_hessians(x0, [])[0, 0, 0]:.4g} 1/km")
"""),
    md(r"""
### A declaration the package refuses

Mistakes are caught when the model is declared, with one line that names the model and the cause. A "measurement" of the
radar's own altitude depends on no state, so it cannot inform the filter:
"""),
    code("""
try:
    declare.model("broken", states=[declare.State(alt, "km"), declare.State(vel, "km/s")],
                  rate=[-vel, g], constants=[declare.Constant(g, G, "km/s^2"),
                                             declare.Constant(a, RADAR_A, "km")],
                  measurements=[declare.Measurement("radar_alt", a, "km", sigma=0.01, range=(0, 100))])
except declare.DeclarationError as err:
    print("DeclarationError:", err)
"""),
    md(r"""
## 3 · A record

The truth is integrated with fourth-order Runge–Kutta in 20 sub-steps per sample, finer than the filters' one Euler step,
so that the filters' model is, as in practice, not exactly the truth. The radar samples at 10 Hz for 30 s with seeded
Gaussian noise of the declared 1-σ. The record is a table: `t`, the measurement column `range` (NaN would mark a missing
sample) and, because this is a simulation, the truth `<state>_true`; `ehf.data.validate` checks it against the model's
schema (the declared ranges included).
"""),
    code("""
DT, SUB, DURATION = 0.1, 20, 30.0
TRUE_X0 = np.array([90.0, 6.0, 3.0])                   # km, km/s, 1/km


def rate(x):
    return np.array([-x[1], G - x[2] * np.exp(-x[0] / SCALE_HEIGHT) * x[1] ** 2, 0.0])


steps = int(round(DURATION / DT)) + 1
x, truth, step = TRUE_X0.copy(), [], DT / SUB
for _ in range(steps):
    truth.append(x)
    for _ in range(SUB):                               # RK4 in SUB sub-steps per sample
        k1 = rate(x); k2 = rate(x + step / 2 * k1); k3 = rate(x + step / 2 * k2)
        x = x + step / 6 * (k1 + 2 * k2 + 2 * k3 + rate(x + step * k3))
truth = np.array(truth)
t = DT * np.arange(steps)
rng = np.random.default_rng(2024)
true_range = np.sqrt(RADAR_M ** 2 + (truth[:, 0] - RADAR_A) ** 2)
record = pd.DataFrame({"t": t, "range": true_range + rng.normal(0.0, RANGE_SIGMA, steps),
                       **{f"{s}_true": truth[:, i] for i, s in enumerate(body.state)}})
record = ehf.data.validate(record, model=body)
decel = -np.array([rate(x_)[1] for x_ in truth])       # km/s^2, braking positive
t_peak = t[np.argmax(decel)]
t_cross = t[np.argmin(np.abs(truth[:, 0] - RADAR_A))]
pulse = (t_peak - 2.5, t_peak + 2.5)                   # the drag pulse, shaded in the figures
print(f"{len(record)} samples, {DT} s apart; the truth starts at {TRUE_X0}, the estimate at {body.x0}")
print(f"peak braking {decel.max() / 9.81e-3:.0f} g at t = {t_peak:.1f} s; "
      f"the body passes the radar's altitude ({RADAR_A:g} km) at t = {t_cross:.1f} s")
print(f"speed at the end: {truth[-1, 1]:.3f} km/s at {truth[-1, 0]:.1f} km")
"""),
    code("""
fig, ax = plt.subplots(1, 3, figsize=(12, 3.2), constrained_layout=True)
ax[0].plot(t, truth[:, 0], "k"); ax[0].axhline(RADAR_A, color="grey", ls=":", label="radar altitude a")
ax[0].set(xlabel="time [s]", ylabel="altitude h [km]", title="altitude"); ax[0].legend(fontsize=8)
ax[1].plot(t, truth[:, 1], "k"); ax[1].set(xlabel="time [s]", ylabel="speed v [km/s]", title="downward speed")
ax2 = ax[1].twinx(); ax2.plot(t, decel / 9.81e-3, color="tab:orange", lw=0.8)
ax2.set_ylabel("braking [g]", color="tab:orange")
ax[2].plot(t, record["range"], ".", ms=1.5, color="tab:blue", label="measured")
ax[2].plot(t, true_range, "k", lw=0.8, label="true")
ax[2].set(xlabel="time [s]", ylabel="range r [km]", title="radar range"); ax[2].legend(fontsize=8)
for a_ in ax:
    a_.axvspan(*pulse, color="orange", alpha=0.12)
plt.show()
"""),
    md(r"""
**What to notice:** the body keeps its speed while the air is thin, then brakes hard in a few seconds (the shaded drag
pulse, at the time printed above) and falls slowly from then on. Its ballistic parameter $\beta$ acts on the motion only
through the drag, so before the pulse the range says almost nothing about it. The range first falls, reaches its
minimum when the body passes the radar's altitude and then rises again: there $H$ is zero.

## 4 · Where the γ limit lands

The H∞ filters need Eq. 15, $P_k^{-1} - \gamma \bar S + H_k^T R^{-1} H_k > 0$, at every step. `ehf.gamma_limit`
finds the largest γ for which a whole run keeps it (a bisection over complete runs). With $\bar S = I$ the scale of γ is
the inverse square of the state's units, here km, km/s and 1/km mixed: γ has no meaning apart from those units.
"""),
    code("""
catalog.register(body)            # known by name in this process (ehf.run and ehf.compare also accept the object)
limits = {f: ehf.gamma_limit(record, f, model=body) for f in ("ehf", "soehf", "aehf")}
for f, lim in limits.items():
    print(f"gamma_limit({f}) = {lim:.3g}")
gamma_lim = min(limits.values())
"""),
    md(r"""
Which step sets the limit? A run at γ = 0 (the EKF's P) records at each step the largest γ that step alone would allow;
γ steps inflate P, so the run at the limit itself is tighter still:
"""),
    code("""
_, _, probe = ehf.compare(record, filters=("ehf",), options={"gamma": 0.0}, model=body)
_, _, at_limit = ehf.compare(record, filters=("ehf",), options={"gamma": 0.99 * gamma_lim}, model=body)
for label, run in (("gamma = 0", probe["ehf"]), ("gamma = 0.99 x limit", at_limit["ehf"])):
    k = int(np.argmin(run.gamma_max))
    P = dict(zip(body.state, run.P_diag[k]))
    print(f"{label}: smallest per-step limit {run.gamma_max[k]:.3g} at t = {t[k]:.1f} s; "
          f"P there: " + ", ".join(f"{s} {P[s]:.3g} ({u})^2" for s, u in zip(body.state, body.state_units)))
"""),
    md(r"""
**What to notice:** the limit is set before the drag pulse, where $\beta$ is still almost unobserved (its variance
dwarfs the others, as printed) and $H$ has no $\beta$ column: each step adds almost no information about $\beta$,
and $\gamma\bar S$ takes away more than it adds unless γ is small. At the limit γ itself inflates $P_{\beta\beta}$ (the second line), which is
why the whole-run limit lies below the per-step one of the γ = 0 run. This is the same structure as the gyro biases of
CBERS-2 (notebook 2): a constant seen only through the dynamics.

## 5 · The five filters

The extended ladder (EKF, EHF, SOEHF and the a-posteriori EHF, `aehf`) and the UKF run any declared model; the MEKF is
a quaternion filter, which runs a model that declares an attitude (`ehf.models.attitude.Attitude`: CBERS-2 and smallsat
do), so it refuses the falling body. Here at γ = half the limit, so that Eq. 15 holds at every step with room to spare:
"""),
    code("""
from ehf.filters import registry
FIVE = ("ekf", "ehf", "soehf", "aehf", "ukf")
print("the filters:", ", ".join(f"{f} ({registry.get(f).label})" for f in registry.NAMES))
try:
    ehf.compare(record, filters=("mekf",), model=body)
except Exception as err:                                  # the MEKF refuses a model without an attitude
    print(f"mekf on {body.name}: {type(err).__name__}: {str(err).splitlines()[0]}")
gamma = 0.5 * gamma_lim
estimates, metrics, results = ehf.compare(record, filters=FIVE, options={"gamma": gamma}, model=body)
first = metrics.drop_duplicates("filter").set_index("filter")
print(f"gamma = {gamma:.3g}; scored window t = {first['t_from'].iloc[0]:.1f} to {first['t_to'].iloc[0]:.1f} s")
print("status:", first["status"].to_dict())
print("share of steps at which Eq. 15 held:", first["feasible_share"].to_dict())
"""),
    code("""
def table(metrics, value):
    return metrics.pivot(index="filter", columns="state", values=value).reindex(
        index=list(dict.fromkeys(metrics["filter"])), columns=list(body.state)).map(lambda v: float(f"{v:.3g}"))

print("RMSE over the scored window (km, km/s, 1/km):")
display(table(metrics, "rmse"))
"""),
    code("""
def error_figure(results, title):
    fig, ax = plt.subplots(2, 3, figsize=(12, 6), constrained_layout=True, sharex=True)
    for i, (s, unit, label) in enumerate(zip(body.state, body.state_units, body.labels)):
        for f, run in results.items():
            look = registry.get(f)
            err, sd = run.x[:, i] - truth[:, i], np.sqrt(run.P_diag[:, i])
            ax[0, i].plot(t, err, color=look.color, label=look.label, **look.style)
            ax[0, i].plot(t, 3 * sd, color=look.color, lw=0.5, alpha=0.6)
            ax[0, i].plot(t, -3 * sd, color=look.color, lw=0.5, alpha=0.6)
            ax[1, i].plot(t, err / sd, color=look.color, label=look.label, **look.style)
        band = 3 * np.sqrt(results["ekf"].P_diag[:, i])
        ax[0, i].set_ylim(-1.5 * band[t > 2].max(), 1.5 * band[t > 2].max())
        ax[0, i].set(ylabel=f"estimate - truth [{unit}]", title=label)
        ax[1, i].axhline(3, color="grey", ls=":"); ax[1, i].axhline(-3, color="grey", ls=":")
        ax[1, i].set(xlabel="time [s]", ylabel="(estimate - truth) / √P [1]")
        for a_ in ax[:, i]:
            a_.axvspan(*pulse, color="orange", alpha=0.12)
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(title + "\\ntop: errors and each filter's ±3√P (thin lines); bottom: the errors in units "
                 "of each filter's own √P, ±3 dotted; shaded: the drag pulse", fontsize=10)
    plt.show()

error_figure(results, f"errors of the five filters at gamma = {gamma:.3g}")
"""),
    md(r"""
**What to notice:** the five filters' errors lie nearly on top of each other (the RMSE table agrees). $\beta$ is learnt
in and just before the pulse, when the drag makes it visible, and its band collapses there; before that the H∞ filters'
band on $\beta$ is wider than the EKF's: that is γ inflating P (section 4). The bottom row is the honesty check: an error
that stays many of its own σ away from zero for seconds is one the filter does not believe possible. In and after the pulse,
every filter's normalised errors run outside ±3 for seconds on end: section 8 explains why, and it is not the H∞
machinery.

## 6 · At γ → 0 the EHF is the EKF

Eqs. 10–12 with γ = 0 are the EKF's equations. The distance of each H∞ filter from the EKF, in units of the EKF's own
standard deviation $\sqrt{P_{ii}}$ at the same step, the largest over the run, for growing γ (a distance below 1e-9 is
rounding, and is printed as such):
"""),
    code("""
rows = []
for frac in (0.0, 0.1, 0.5, 0.9):
    _, _, res = ehf.compare(record, filters=("ekf", "ehf", "soehf", "aehf"),
                            options={"gamma": frac * gamma_lim}, model=body)
    sd = np.sqrt(res["ekf"].P_diag)
    for f in ("ehf", "soehf", "aehf"):
        gap = (np.abs(res[f].x - res["ekf"].x) / sd).max(axis=0)
        rows.append({"gamma / limit": frac, "filter": f,
                     **{s: f"{v:.2g}" if v >= 1e-9 else "< 1e-9" for s, v in zip(body.state, gap)}})
pd.DataFrame(rows).set_index(["gamma / limit", "filter"])
"""),
    md(r"""
**What to notice:** at γ = 0 the EHF and the a-posteriori EHF are the EKF to rounding (the first rows). The SOEHF is not
quite: its second-order terms do not vanish with γ, and move it by a small fraction of a σ (section 7 looks at them). As γ
grows, all three move away from the EKF, most in $\beta$, the state whose P γ inflates most (section 4), up to the
distances of the last rows near the limit. Below its limit, an H∞ filter on this record is an EKF with a larger P that
weighs the early, uninformative steps differently.

## 7 · Do the second-order terms change anything?

The SOEHF adds second-order terms (the traces of the Hessians against $\bar P$ in Eq. 11). The largest difference
between the SOEHF and the EHF over the run, per state, beside the EHF's RMSE; and, as a measure of how curved the range
is over the filter's uncertainty, the second-order term of a Taylor expansion of $h$,
$\tfrac12 \,\partial^2 r/\partial h^2\, P_{hh}$ (exact here: the Hessian of $r$ has only that entry), in units of the
radar's noise:
"""),
    code("""
gap = np.abs(results["soehf"].x - results["ehf"].x).max(axis=0)
ehf_rmse = table(metrics, "rmse").loc["ehf"]
for s, unit, d, r in zip(body.state, body.state_units, gap, ehf_rmse):
    print(f"{s}: largest |SOEHF - EHF| {d:.2g} {unit}, the EHF's RMSE {r:.3g} {unit}")
ekf = results["ekf"]
curv = np.array([0.5 * body.h_hessians(x_, [])[0, 0, 0] * P[0] for x_, P in zip(ekf.x, ekf.P_diag)])
k = int(np.argmax(curv[t > 1])) + int(np.sum(t <= 1))
print(f"largest curvature term after the first second: {curv[k] / RANGE_SIGMA:.2g} radar sigmas at t = {t[k]:.1f} s; "
      f"at t = {t_cross:.1f} s (H = 0): {curv[np.argmin(np.abs(t - t_cross))] / RANGE_SIGMA:.2g}")
"""),
    md(r"""
**What to notice:** the second-order terms change nothing that matters on this record: the SOEHF differs from the EHF by far less than
the EHF's own error (printed). The reason is in the second line: with a range measured ten times a second, the altitude is
known so well that the curvature of $r$ over the filter's spread is a tiny fraction of the radar noise, even where
$H = 0$. Athans et al. found second-order filters better with sparser measurements and large initial errors;
notebook 2 finds the same inertness on CBERS-2 for the paper's η and ξ.

## 8 · Is P honest? NEES

With truth, `metrics` carries each state's NEES, the mean of $e_i^2/P_{ii}$: about 1 for a filter whose P describes
its errors, much more for an overconfident one. Per state over the scored window, and for the EKF in windows of the run:
"""),
    code("""
print("NEES over the scored window:")
display(table(metrics, "nees"))

def nees_windows(run):
    windows = {"before the pulse": t < pulse[0], "the pulse": (t >= pulse[0]) & (t <= pulse[1]),
               "after": t > pulse[1]}
    e2 = (run.x - truth) ** 2 / run.P_diag
    return pd.DataFrame({w: e2[mask].mean(axis=0) for w, mask in windows.items()},
                        index=list(body.state)).T.map(lambda v: float(f"{v:.2g}"))

print("the EKF's NEES by window:")
display(nees_windows(results["ekf"]))
worst = table(metrics, "nees").idxmax()
print("the filter with the highest NEES, per state:", worst.to_dict())
"""),
    md(r"""
**What to notice:** before the pulse the EKF's NEES is near or below 1; in the pulse it jumps far above, and after it stays
high (the window table). The filter is overconfident, and every filter shares it (the NEES table above; the UKF is the
worst, as the last line says). The cause is the model, not the
filter: the declared dynamics are one Euler step per 0.1 s, the truth is integrated finely, and in the pulse, where the
braking changes within a second, the Euler step's error is far larger than the declared process noise admits. The
remedy a Kalman-filter user knows: a Q that covers the model error. The same declaration with ten times the random walk on
the altitude and the speed (`walk`, nothing else changed):
"""),
    code("""
tuned = falling_body("falling_body_q", alt_walk=1e-2, speed_walk=1e-2)
catalog.register(tuned)
limit_q = ehf.gamma_limit(record, "ehf", model=tuned)
print(f"gamma_limit(ehf) with the larger Q: {limit_q:.3g} (it was {limits['ehf']:.3g})")
_, metrics_q, results_q = ehf.compare(record, filters=FIVE, options={"gamma": 0.5 * limit_q}, model=tuned)
print("status:", metrics_q.drop_duplicates("filter").set_index("filter")["status"].to_dict())
print("NEES over the scored window:")
display(table(metrics_q, "nees"))
print("the EKF's NEES by window:")
display(nees_windows(results_q["ekf"]))
print("the filter with the highest NEES, per state:", table(metrics_q, "nees").idxmax().to_dict())
change = table(metrics_q, "rmse").loc["ekf"] / table(metrics, "rmse").loc["ekf"]
print("the EKF's RMSE with the larger Q over that with the smaller:", change.map(lambda v: float(f"{v:.2g}")).to_dict())
print("RMSE over the scored window:")
table(metrics_q, "rmse")
"""),
    code("""
error_figure(results_q, f"the same with ten times the walk on altitude and speed, gamma = {0.5 * limit_q:.3g}")
"""),
    md(r"""
**What to notice:** with a Q that admits the model error, the NEES comes down towards 1 (compare the two NEES tables), and the
altitude and speed errors over the scored window shrink as well, while β's hardly changes (the ratios printed): a filter that trusts a wrong model too much
weighs the measurements too little. The pulse remains the hardest stretch, with a NEES still above 1 (the window table),
and the normalised errors still leave ±3 there (the bottom row). The five filters still agree with each other, and the UKF,
which propagates the same Euler step through its sigma points, is still the least honest: a model error is fixed in the
model or in Q, not by the choice of filter. The γ limit moved only a little (printed): a larger Q makes P larger, and γ
must stay below $1/P$ in the poorly observed direction.

## 9 · The SOEHF's η

A caveat found on `tests/models/tracker.py` (a robot with states in metres): with the paper's η = 0.9 the SOEHF can
diverge on models with large state units, and η = 1.0 cures it there. On this model, at 0.9 × its own limit, with
`ehf.run` (one filter; it returns the estimates table):
"""),
    code("""
gamma_soehf = 0.9 * limits["soehf"]
runs = {eta: ehf.run(record, "soehf", {"gamma": gamma_soehf, "eta": eta}, model=body) for eta in (0.9, 1.0)}
for eta, est in runs.items():
    err = np.abs(est[list(body.state)].to_numpy() - truth).max(axis=0)
    print(f"eta = {eta}: {len(est)} of {len(record)} steps, Eq. 15 held at every step: {bool(est['feasible'].all())}; "
          "largest error " + ", ".join(f"{s} {e:.3g} {u}" for s, e, u in zip(body.state, err, body.state_units)))
diff = np.abs(runs[0.9][list(body.state)].to_numpy() - runs[1.0][list(body.state)].to_numpy()).max(axis=0)
print("largest difference between the two:", ", ".join(f"{s} {d:.2g}" for s, d in zip(body.state, diff)))
"""),
    md(r"""
**What to notice:** here η does not matter: both runs finish, and they differ by far less than the errors (printed). The
states are declared in km, km/s and 1/km; had they been declared in metres, the same physics would put far larger
numbers into $P$, $\bar P$ and γ's scale. With $\bar S = I$, units are part of an H∞ filter's tuning.

## What to take away

- **A model is one declaration.** The package derived $F$, $H$ and the Hessians, wrote them as code and compiled the
  filters for them; sections 1–2 show every piece, and a mistake is refused in one line.
- **Sparsity and curvature.** Only the drag and the range are curved (the non-zero counts of section 2), and on this record
  the curvature is tiny against the noise, so the SOEHF is the EHF to within small differences (section 7).
- **γ has a limit, set by the least observed state.** Here the ballistic parameter before the drag pulse sets it (section 4); below
  it the H∞ filters are the EKF at γ = 0 and move away from it smoothly as γ grows (section 6).
- **Check P against the truth.** The NEES exposed a model error that every filter shared; Q, not the choice of
  filter, fixed it (section 8).
- **Bring your own.** The same declaration in a file with `model()` (and, optionally, `simulate(seed, duration, dt)`) runs from the
  command line with `--model path/to/file.py` (`tests/models/tracker.py` is such a file).
"""),
]
