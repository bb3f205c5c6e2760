"""Cells of notebooks/00_hinf_primer.ipynb (written and executed by notebooks/build.py)."""

from common import md, code, SETUP, WIDGET

NAME = "00_hinf_primer.ipynb"

CELLS = [
    md(r"""
# 0 · An H∞ primer: from the minimax cost to the recursion

This notebook is for a reader who knows the Kalman filter and the EKF and has never met H∞ filtering. It follows the paper
(Silva, Kuga & Zanardi, Section 2) from its cost, Eqs. 5–9, to its recursion, Eqs. 10–15. Each idea is shown on a model small
enough to work by hand, and every filter run goes through the workbook's own filters (`ehf.filters`, on the models of
`ehf.examples`). The plotting code is in `ehf/teaching.py`. The filter's own code is printed here, with its equation numbers.

The sliders need a running kernel. Below each slider there is a figure at the slider's starting value, so the notebook can
also be read without one. The answers to the exercises at the end are hidden until you click them.

Contents:
1. The game and what γ promises (Eqs. 5–9)
2. One step of the game, for a scalar state (Eq. 15)
3. The information form of Eqs. 12 and 15
4. What γ buys: recovery against noise
5. EKF, EHF and SOEHF: what differs (Eqs. 10–15, with the code)
6. Units and S̄, on an angle + bias model
7. Eq. 15 along a real CBERS-2 run
8. Second-order terms: why, and how large they are on CBERS-2
9. Exercises, and references
"""),
    SETUP,
    code("""
import inspect
import ipywidgets as w
from ehf import data, recursion, teaching as T
from ehf.options import Options
"""),
    md(r"""
## 1 · The game and what γ promises

The model is Eq. 1: $x_{k+1} = f(x_k, u_k) + w_k$ and $y_k = h(x_k) + v_k$. The Kalman filter treats $w$, $v$ and the initial
error as random, with known covariances, and minimises the *expected* squared error. The H∞ filter assumes less. It lets an
**adversary** choose the initial error $x_0 - \hat x_0$ and the disturbances $w_k$, $v_k$, and asks for an estimate whose error
stays small compared with whatever the adversary spends. That is the ratio of Eq. 5:

$$J_1 = \frac{\sum_{k=0}^{N-1} \|x_k - \hat x_k\|^2_{\bar S}}
{\|x_0 - \hat x_0\|^2_{P_0^{-1}} + \sum_{k=0}^{N-1}\big(\|w_k\|^2_{Q^{-1}} + \|v_k\|^2_{R^{-1}}\big)} \qquad (5)$$

Here $\|a\|^2_M = a^T M a$, and $\bar S = L^T S L$ weights the errors we care about (the paper takes $L = S = I$). Read this way,
$P_0$, $Q$ and $R$ are no longer covariances: they are **weights** that say how expensive each kind of disturbance is for the
adversary.

Minimising the worst $J_1$ directly is hard. The paper instead fixes a level and asks for an estimator that keeps

$$J_1 < \frac{1}{\gamma} \qquad (6)$$

for *every* disturbance. A larger γ is a tougher promise. Multiplying out gives the cost of Eqs. 7 and 9, which is negative
exactly when Eq. 6 holds:

$$J = -\frac1\gamma\|x_0 - \hat x_0\|^2_{P_0^{-1}} + \sum_{k=0}^{N-1}\Big[\|x_k - \hat x_k\|^2_{\bar S}
 - \frac1\gamma\big(\|w_k\|^2_{Q^{-1}} + \|y_k - h(x_k)\|^2_{R^{-1}}\big)\Big] \qquad (9)$$

and the filter is the saddle point of the game $J^* = \min_{\hat x}\max_{w, y, x_0} J$ (Eq. 8). The estimator moves first and
the adversary answers. A saddle point exists only while the adversary's side of the game is bounded, and that condition is
Eq. 15.

**Two conventions.** The literature writes the same bound in two ways, and a γ from one book is not a γ from another:

| | this paper, and Simon (2006, ch. 11), who calls it θ | Hassibi, Sayed & Kailath; Shaked & Theodor; most control texts |
|---|---|---|
| the bound | $J_1 < 1/\gamma$ | $J_1 < \gamma_H^2$ |
| Eq. 15 | $P^{-1} - \gamma \bar S + H^T R^{-1} H > 0$ | $P^{-1} - \gamma_H^{-2} \bar S + H^T R^{-1} H > 0$ |
| the Kalman filter | $\gamma = 0$ | $\gamma_H \to \infty$ |
| a tougher filter | larger γ | smaller $\gamma_H$ |

So $\gamma = 1/\gamma_H^2$. **Units:** the denominator of Eq. 5 is a pure number (each disturbance is weighted by the inverse of
its own weight), and the numerator has the units of the state squared when $\bar S = I$. So $1/\gamma$ has the units of the
state squared, and **γ has the inverse square of the state's units**. The same γ means different things in deg and in rad
(section 6).

The first figure checks Eq. 6 on the smallest model there is: a scalar random walk, $x_{k+1} = x_k + w_k$, $y_k = x_k + v_k$,
over 40 steps. For each γ, `ehf.guarantee.adversarial_disturbances` computes the disturbance that maximises $J_1$ exactly (on a
linear model the worst case is an eigenvalue problem). Gaussian disturbances, the Kalman filter's assumption, are drawn for
comparison.
"""),
    code("""
energy = T.energy_ratios([0.0, 0.2, 0.4, 0.6, 0.8, 0.95])
T.plot_energy_ratios(energy)
plt.show()
energy.map(lambda v: float(f"{v:.4g}"))
"""),
    md(r"""
**What to notice:** the worst case of every H∞ filter (red dots) stays under its bound 1/γ (black), and it gets close to the
bound as γ grows. The Kalman filter has a worst case too (blue line); the H∞ filters trade some of their performance under
Gaussian noise (the dashed line, well below either) for a smaller worst case. The promise holds for the *predicted* estimate
$\hat x_k$, the one made before $y_k$ arrives (the README's section "What the H∞ promise needs, tested" explains why, and
when it fails).
"""),
    md(r"""
## 2 · One step of the game, for a scalar state

Take one step with a scalar state: a prior estimate $\hat x_0 = 0$ with weight $p$, one measurement $y = x + v$ with weight $r$,
and error weight $s$. Multiplied by γ, the cost of Eq. 9 is

$$\gamma J = \gamma s\,(x - \hat x)^2 - \frac{(x - \hat x_0)^2}{p} - \frac{(y - x)^2}{r}.$$

The adversary chooses the true $x$ (that is, the initial error and the measurement noise together). As a function of $x$ this
is a parabola with curvature $-2a$, where

$$a = \frac1p + \frac1r - \gamma s \qquad \text{(Eq. 15 for one scalar step: } P^{-1} + H^TR^{-1}H - \gamma\bar S\text{)}.$$

While $a > 0$ the parabola opens downwards: the adversary has a best reply, the estimator's worst-case cost is a parabola in
$\hat x$, and its minimum is the estimate. Once $a \le 0$ the parabola opens upwards: the adversary can make the cost as large
as it likes, **whatever** $\hat x$ is, and no minimiser exists. Move γ past $\gamma_{max} = (1/p + 1/r)/s$ and watch the left
panel turn over.
"""),
    code(WIDGET + """
T.interactive(T.plot_scalar_game, gamma=w.FloatSlider(value=1.5, min=0.0, max=3.0, step=0.05, description="γ"))
"""),
    md("At the slider's starting value, γ = 1.5 (with p = r = s = 1, so γ_max = 2):"),
    code("""
T.plot_scalar_game(1.5)
plt.show()
for gamma in (0.0, 1.5, 1.99, 2.0):
    g = T.scalar_game(p=1.0, r=1.0, gamma=gamma)
    print(f"γ = {gamma:4}: Eq. 15 value {g['a']:5.2f}; the minimiser is x̂ = {g['xhat']:.3f}; "
          f"curvature of the worst-case cost {g['curvature']:.4g}")
"""),
    md(r"""
**What to notice:** in this one-step game the minimiser does not move with γ. It is the information-weighted average
$(\hat x_0/p + y/r)/(1/p + 1/r)$, the Kalman estimate. What γ changes is how steep the worst-case cost is around it (the
curvature grows without limit as γ approaches $\gamma_{max}$), and over many steps that steepness enters P through Eq. 12. At
γ = γ_max exactly the minimiser is gone (printed as `nan`). In one step, γ can only make the estimate cease to exist. Over many
steps it changes the gain, as the next two sections show.
"""),
    md(r"""
## 3 · The information form of Eqs. 12 and 15

Eq. 12 is $P_{k+1} = F_k P_k M_k^{-1} F_k^T + Q$ with $P_k M_k^{-1} = (P_k^{-1} - \gamma\bar S + H_k^TR^{-1}H_k)^{-1}$. Take
$F = I$ and $Q = 0$ and invert:

$$P_{k+1}^{-1} = \underbrace{P_k^{-1} + H_k^TR^{-1}H_k}_{\text{the Kalman information update}} - \gamma\bar S.$$

**Each step of Eq. 12 is the Kalman information update minus γS̄**, and Eq. 15 is the condition that what is left,
$P_{k+1}^{-1}$, is still positive definite. A measurement adds $H^TR^{-1}H$; every step, measured or not, removes $\gamma\bar S$.
So Eq. 15 fails once γS̄ has removed more than the measurements (and $P_0^{-1}$) have added, in some direction of the state.
With $Q \neq 0$ or $F \neq I$ the bookkeeping is no longer a plain sum, but the mechanism is the same.

The example: a constant, $x_{k+1} = x_k$, measured directly with $r = 4$, so each measurement adds $1/r = 0.25$ to the
information. Its sensor is off from step 20 to step 60. Before running the filter we can predict the information
$P_k^{-1} = P_0^{-1} + \sum (h^2/r - \gamma s)$ and the first step at which it would reach zero. Then the package's EHF runs,
with the Eq. 15 policy `"raise"`, so it stops at the first step where Eq. 15 fails.
"""),
    code(WIDGET + """
T.interactive(T.plot_information, gamma=w.FloatSlider(value=0.1, min=0.0, max=0.3, step=0.005, description="γ", readout_format=".3f"))
"""),
    md("At the slider's starting value, γ = 0.1:"),
    code("""
T.plot_information(0.1)
plt.show()
for gamma in (0.05, 0.1, 0.2, 0.3):
    run = T.information_run(gamma)
    n = len(run["observed"])
    gap = np.abs(run["observed"] - run["predicted"][:n]).max()
    if run["predicted_failure"] is None and run["observed_failure"] is None:
        outcome = "Eq. 15 holds at every step, as predicted, and the filter ran to the end"
    else:
        outcome = (f"Eq. 15 fails at step {run['predicted_failure']} (predicted) and the filter stopped at step "
                   f"{run['observed_failure']} (observed)")
    agree = "agree to rounding (within 1e-12)" if gap < 1e-12 else f"differ by {gap:.2g}"
    print(f"γ = {gamma}: {outcome}; predicted and observed information {agree}.")
"""),
    md(r"""
**What to notice:** the filter's $1/P_k$ (red dots) lies on the predicted line, and it stops exactly at the predicted step.
During the outage the information falls by γs every step, because nothing is adding any. At small γ the information banked
before the outage lasts through it; at γ = 0.2 it does not. Above $\gamma = 1/r = 0.25$ even the measured steps lose
information, and the filter fails before the outage begins.

This is the whole story of the CBERS-2 filters at the paper's γ (section 7): the gyro biases are observed only through the
slow drift of the attitude, so each step adds little information about them, and γS̄ removes more than that.
"""),
    md(r"""
## 4 · What γ buys: recovery against noise

Why accept a filter that can fail? Because γ buys speed. Take the random walk $x_{k+1} = x_k + w_k$, $y_k = x_k + v_k$ with
$q = 10^{-3}$, $r = 1$, and $s = 1$, so Eq. 15 holds for every γ < 1. At step 100 the true state jumps by 1, a disturbance the
weights call very unlikely (it is about 30 standard deviations of $w$). Each filter starts at its own steady-state P. The
right panel puts each γ's recovery time, computed on the jump alone, against the error its estimate shows under the noise
alone.
"""),
    code("""
gammas = [0.0, 0.5, 0.9, 0.99]
T.plot_step_response(gammas)
plt.show()
T.step_response(gammas).map(lambda v: float(f"{v:.4g}"))
"""),
    md(r"""
**What to notice:** as γ rises towards its limit, the steady-state P and the gain grow, the estimate catches the jump in far
fewer steps, and it lets through more measurement noise. This is the Kalman filter's own trade-off between Q and R, reached
from a different direction: the Kalman filter gets a faster filter by claiming more process noise, the H∞ filter by asking for
a smaller worst-case ratio. The price is the same. What γ does not buy is lower error under the noise the filter was tuned for:
there the Kalman filter (γ = 0) is best.
"""),
    md(r"""
## 5 · EKF, EHF and SOEHF: what differs

All three filters in this workbook are one recursion, in the paper's *one-step predictor* form. It carries the predicted
estimate $x_k$ and matrix $P_k$ (made before $y_k$) and goes straight to $x_{k+1}$, $P_{k+1}$. The textbook EKF splits the same
step into an update and a prediction; the table maps one onto the other.

<div style="border: 2px solid #555; padding: 0.6em 1em; margin: 0.5em 0; border-radius: 4px">

| | EKF | EHF (first order) | SOEHF (second order) |
|---|---|---|---|
| $M_k$ in Eqs. 10 and 12 | $I + H^TR^{-1}HP_k$ | $I - \gamma\bar SP_k + H^TR^{-1}HP_k$ | the same as the EHF |
| gain, Eq. 10: $K_k = P_kM_k^{-1}H^TR^{-1}$ | $= P_kH^T(HP_kH^T + R)^{-1}$, the Kalman gain | larger, in the directions $\bar S$ weights | the same as the EHF |
| matrix, Eq. 12 | $P_{k+1} = F(P_k^{-1} + H^TR^{-1}H)^{-1}F^T + Q$ | $P_{k+1} = F(P_k^{-1} + H^TR^{-1}H - \gamma\bar S)^{-1}F^T + Q$ | the same as the EHF |
| Eq. 15 | always holds | must hold at every step | must hold at every step |
| state, Eq. 11 | $f(x_k) + F_kK_k\tilde y_k$ | the same | $+\tfrac12\sum_i e_i\,\mathrm{tr}[\partial^2 f_i/\partial x^2\,\bar P_k]$ |
| residual | $y_k - h(x_k)$ | the same | $-\tfrac12\sum_i e_i\,\mathrm{tr}[\partial^2 h_i/\partial x^2\,\bar P_k]$ |
| extra state | none | none | $\lambda_k$ (Eq. 13) and $\bar P_k$ (Eq. 14) |

</div>

**γ = 0 gives the Kalman gain** because $P(I + H^TR^{-1}HP)^{-1}H^TR^{-1} = (P^{-1} + H^TR^{-1}H)^{-1}H^TR^{-1}
= PH^T(HPH^T + R)^{-1}$ (the matrix inversion lemma). **The predictor form is predict/update in one line:** the textbook's
update $x^+ = x_k + K_k\tilde y_k$, $P^+ = (P_k^{-1} + H^TR^{-1}H)^{-1}$ followed by the prediction
$x_{k+1} = f(x^+)$, $P_{k+1} = FP^+F^T + Q$ gives Eq. 11 once $f(x_k + K\tilde y) \approx f(x_k) + F_kK\tilde y$ (exact
for a linear f). The workbook reports $x^+$ as its estimate.

This is the code that runs, in `ehf/recursion.py` (the reference engine runs it as it stands; the compiled engine runs
the same functions written as fixed-size loops, `ehf/kernel.py`, which `tests/test_kernel.py` holds equal to these).
The equation functions:
"""),
    code("""
print(T.source(recursion.information, recursion.eq15_check, recursion.prior_allows, recursion.gain,
               recursion.predicted_state, recursion.predicted_matrix, recursion.multiplier,
               recursion.quadratic_error))
"""),
    md(r"""
And the part of `recursion.step` that calls them. The rung is chosen by `hinf` (Eq. 15 and γ) and `second` (Eqs. 13–14 and the
trace terms). `g` is the γ the step actually runs: the default Eq. 15 policy, `"guard"`, sets it to 0 (an EKF step) wherever
the a-priori condition $P^{-1} - \gamma\bar S > 0$ lacks a 10 % margin.
"""),
    code("""
print(T.step_core())
"""),
    md(r"""
The table's two claims, checked on the pendulum of `ehf.examples` (the state in rad and rad/s, observed through
$\sin$ of the angle) with the package's own functions:
"""),
    code("""
from ehf.examples import Pendulum
pend = Pendulum()
x, P, R = np.array([0.4, -0.2]), np.array([[0.09, 0.01], [0.01, 0.04]]), np.array([[0.01]])
H = pend.H(x)
A, HtRinv = recursion.information(np.linalg.inv(P), H, np.linalg.inv(R))
K_predictor = recursion.gain(np.linalg.inv(A), HtRinv)                  # Eq. 10 at γ = 0
K_kalman = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
gap = np.abs(K_predictor - K_kalman).max()
print("Eq. 10 at γ = 0 and the Kalman gain", "agree to rounding (within 1e-12)" if gap < 1e-12 else f"differ by {gap:.2g}")
y_res = np.array([0.05])
one_line = recursion.predicted_state(pend.f(x), pend.F(x), K_predictor, y_res, None, None, False)
two_steps = pend.f(x + K_predictor @ y_res)
print(f"Eq. 11 (one line) and update-then-predict differ by {np.abs(one_line - two_steps).max():.1e} rad or rad/s: "
      f"second order in the update K ỹ = {np.abs(K_predictor @ y_res).max():.3f}")
E = A - 0.5 * np.eye(2)
print(f"at γ = 0.5 the gain grows from {np.linalg.norm(K_kalman):.3f} to {np.linalg.norm(recursion.gain(np.linalg.inv(E), HtRinv)):.3f} (norm)")
"""),
    md(r"""
**What to notice:** the Kalman gain and Eq. 10 at γ = 0 agree to rounding. The one-line predictor and the two-step form differ
only at second order in the update, because the pendulum's $f$ is curved. γ makes the gain larger, as in section 4.
"""),
    md(r"""
## 6 · Units and S̄, on an angle + bias model

CBERS-2's state mixes angles (deg) and gyro biases (deg/h). A two-state model shows what that does to γ. The angle is measured
(noise 0.05°, every 0.5 s); the bias is not, and is seen only through the drift it causes,
$\text{angle}_{k+1} = \text{angle}_k - \Delta t\,\text{bias}_k$. The table gives the largest γ that keeps the a-priori condition
and Eq. 15 at every step of a minute of this model (120 steps; `ehf.guarantee.gamma_limits`, from the Riccati recursion alone). The same
physical filter is written in deg and deg/h, then in rad and rad/s, with three choices of S̄:
"""),
    code("""
limits = T.angle_bias_limits()
limits.map(lambda v: float(f"{v:.4g}"))
"""),
    code("""
deg = limits.loc[("deg, deg/h", "angle only"), "gamma_prior"]
rad = limits.loc[("rad, rad/s", "angle only"), "gamma_prior"]
print(f"angle only: the a-priori limit is {deg:.4g} in 1/deg² and {rad:.4g} in 1/rad², a factor {rad / deg:.1f} "
      f"= (180/π)² = {(180 / np.pi) ** 2:.1f}")
b_deg = limits.loc[("deg, deg/h", "bias only"), "gamma_prior"]
b_si = limits.loc[("rad, rad/s", "bias only"), "gamma_prior"]
print(f"bias only: {b_deg:.4g} in 1/(deg/h)² and {b_si:.4g} in 1/(rad/s)², a factor {b_si / b_deg:.3g} "
      f"= (180 · 3600/π)² = {(180 * 3600 / np.pi) ** 2:.3g}")
"""),
    md(r"""
**What to notice:**
- **γ carries units.** Changing the units of the state changes every limit by the square of the conversion factor.
- **S̄ = I is not a neutral choice.** In deg and deg/h, S̄ = I gives the same limit as weighting the bias alone: the bias,
  which the measurements barely reach, sets the limit. In rad and rad/s, S̄ = I gives the same limit as weighting the angle
  alone, because one rad/s of bias is an enormous bias and the filter knows it to a tiny fraction of one.
- **The same γ = 1/3** is far above the deg, deg/h limit and far below the rad, rad/s one. That is the workbook's finding
  about the paper's γ (notebook 2), on two states.
"""),
    md(r"""
## 7 · Eq. 15 along a real CBERS-2 run

Now the shipped one-orbit record (simulated, 2 Hz, with truth), with the paper's S̄ = I in deg and deg/h. Each curve is one run of
the EHF with the policy `"raise"`, and shows, step by step, the largest γ for which Eq. 15 would hold given that run's P
(`RunResult.gamma_max`). The shaded bands are the windows in which the two digital sun sensors see the sun, found in the
record itself:
"""),
    code("""
record = data.load(data.shipped("default"))
windows = T.sensor_windows(record)
for name, start, end in windows:
    print(f"{name.upper()} sees the sun from {start:.1f} to {end:.1f} min")
runs = {f"P of the run at γ = {g:.4g}" + (" (the EKF's P)" if g == 0 else ""): T.eq15_along_run(record, Options(), g, stop_ok=True)
        for g in (0.0, 0.001, 0.0015, 1 / 3)}
T.plot_eq15_along_run(runs, windows, (("paper's γ = 1/3", 1 / 3), ("γ = 0.0015", 0.0015)))
plt.show()
for label, table in runs.items():
    stop = table.attrs["stopped"]
    end = "ran to the end" if stop is None else f"stopped at {table.minutes[stop]:.1f} min (step {stop}), where the largest γ had fallen to {table.gamma_max[stop]:.2g}"
    print(f"{label}: smallest per-step largest γ {np.nanmin(table.gamma_max):.3g}; {end}")
"""),
    md(r"""
**What to notice:**
- **The sun sensors carry the information.** Before the sun windows (the first 24 min) only the Earth sensors (roll, pitch)
  measure, yaw and the gyro biases are weakly observed, and the largest γ is lowest. Once the DSS see the sun it rises by orders
  of magnitude and keeps rising after they stop, while the information banked in the window lasts.
- **The per-step largest γ is not the limit of a run.** With the EKF's P (γ = 0) the smallest per-step value is in the
  single digits, yet a run at γ = 0.0015 fails before the first sun window. Running γ changes P itself: each step removes γS̄
  (section 3), the bias information drains, the per-step largest γ of *that* run falls, and when it meets the γ being run,
  Eq. 15 fails. The largest γ a whole run survives (`ehf.gamma_limit`, by bisection over whole runs) is the honest limit; the
  README gives it for this record.
- **The paper's γ = 1/3** is below the EKF's curve, but more than two hundred times the γ = 0.0015 that already fails; its run
  drains the information within seconds and stops (printed above). Under the default policy `"guard"` the filters take
  EKF steps there instead (notebook 2).
"""),
    md(r"""
## 8 · Second-order terms: why, and how large they are on CBERS-2

The EKF and the EHF predict a nonlinear function of an uncertain state by the function of the estimate: $E[h(x)] \approx h(\hat
x)$. For a Gaussian x that is biased wherever h is curved. A second-order Taylor step adds $\tfrac12 h''(\hat x)\sigma^2$ to the
mean, which is what the SOEHF's trace terms $\tfrac12\mathrm{tr}[\partial^2 h_i/\partial x^2\,\bar P]$ do, with its quadratic
error matrix $\bar P$ in place of $\sigma^2$. Here a Gaussian angle goes through the pendulum's $h(x) = \sin x$; the slider is
its standard deviation.
"""),
    code(WIDGET + """
T.interactive(T.plot_gaussian_through, mu=w.FloatSlider(value=1.0, min=-1.5, max=1.5, step=0.05, description="μ [rad]"),
               sigma=w.FloatSlider(value=0.5, min=0.0, max=1.2, step=0.05, description="σ [rad]"))
"""),
    md("At the sliders' starting values, μ = 1 rad and σ = 0.5 rad:"),
    code("""
T.plot_gaussian_through(1.0, 0.5)
plt.show()
for sigma in (0.05, 0.5, 1.0):
    g = T.gaussian_through(1.0, sigma)
    print(f"σ = {sigma} rad: mean of sin x {g['mean']:.4f}; first order {g['first']:.4f} (off by {g['first'] - g['mean']:+.4f}); "
          f"second order {g['second']:.4f} (off by {g['second'] - g['mean']:+.4f})")
"""),
    md(r"""
**What to notice:** at σ = 0.5 rad the first-order prediction is visibly off and the second-order one nearly removes the error.
At σ = 0.05 rad the first-order error is already below 0.001, because it grows with σ²; on CBERS-2 the attitude uncertainty is
smaller still, hundredths of a degree. Second order matters only when the uncertainty is large compared with the curvature's scale.

So how large are the terms on CBERS-2? The next cell runs the SOEHF at the paper's parameters through the shipped record with the
reference engine, step by step, and evaluates the DSS trace terms with the $\bar P_k$ the filter actually carries. For scale, the
same terms are computed with $P_k$ in place of $\bar P_k$: that is what a Gaussian second-order filter would add.
"""),
    code("""
sizes = T.second_order_sizes(record, Options(), every=2)
T.plot_second_order_sizes(sizes, windows)
plt.show()
for dss in ("dss1", "dss2"):
    print(f"while {dss.upper()} sees the sun, its largest term is {sizes[f'h_pbar_{dss}'].abs().max():.2g}° with the SOEHF's P̄ "
          f"and {sizes[f'h_P_{dss}'].abs().max():.2g}° with P; the DSS noise is 0.05°")
print(f"the largest term of the state prediction: {sizes.f_pbar_max.max():.2g} with P̄, {sizes.f_P_max.max():.2g} with P "
      f"(deg or deg/h per step)")
"""),
    md(r"""
**What to notice:** the DSS trace terms are far below the DSS noise along the whole record, with the SOEHF's $\bar P$ and even
with $P$ in its place; the terms of the state prediction are smaller still. The attitude errors are hundredths of a degree, and
the trace terms grow with the square of the uncertainty, so they are second order in a very small number. That is
why the SOEHF and the EHF give practically the same estimates in notebooks 2 and 4, and it is also why Eqs. 13–14's parameters
η and ξ, which only shape $\bar P$, change little: η sets how long $\bar P$ remembers (1/(1 − η) steps, seconds at 2 Hz), and
ξ divides the multiplier λ at each step (Eq. 13 with F ≈ I is roughly $\lambda_{k+1} \approx (\ldots)/(1 + \xi)$), so only a
small ξ makes $\bar P$ large.

The honest summary: on these data the second-order part of the SOEHF is a correction of a correction. The case for it would
need a state whose uncertainty is large compared with the scale on which h and f bend, such as a large initial attitude error.
"""),
    md(r"""
## 9 · Exercises

1. **Conventions.** A paper reports an H∞ filter "with γ = 10" in the $\gamma_H$ convention. Which γ of this workbook is it?

<details><summary>Answer</summary>

$\gamma = 1/\gamma_H^2 = 0.01$, in the inverse square of that paper's state units. Before comparing with this workbook, convert
the units too (section 6).
</details>

2. **One step.** In section 2, with p = 1, r = 1 and s = 1, the minimiser disappears at γ = 2. Where does it disappear with
   r = 0.25 (a four times better sensor)? Why does a better sensor allow a larger γ?

<details><summary>Answer</summary>

$\gamma_{max} = (1/p + 1/r)/s = 1 + 4 = 5$. The measurement adds more information ($1/r$), so γ can remove more before the
adversary's payoff turns over. Check it with `T.scalar_game(1.0, 0.25, 5.0)["a"]`, which is 0.
</details>

3. **Information form.** In section 3 (P₀ = 1, r = 4, outage from step 20 to 60), find by hand the largest γ for which the
   filter survives the outage, and check it with the slider.

<details><summary>Answer</summary>

The information after step k (for k ≤ 60) is $1 + 20\,(0.25 - \gamma) - (k - 20)\gamma$. At the end of the outage, k = 60:
$1 + 5 - 60\gamma > 0$, so γ < 0.1. Exactly at γ = 0.1 the information reaches zero at the last outage step and Eq. 15 fails
there: `T.information_run(0.1)["predicted_failure"]` is 59. Any γ slightly below 0.1 survives.
</details>

4. **What γ buys.** In section 4, why can γ not reach 1?

<details><summary>Answer</summary>

With $F = 1$, each step's information changes by $1/r - \gamma s = 1 - \gamma$ before Q is added back. At γ = 1 the measurement
adds nothing net, the steady state of Eq. 12 has no solution and P grows without bound; above 1 Eq. 15 fails.
</details>

5. **Units.** The paper's γ = 1/3 is applied to a state in deg and deg/h with S̄ = I. What S̄ in rad and rad/s describes the
   same filter?

<details><summary>Answer</summary>

The error energy $e^T\bar S e$ must be the same number. With $e_\text{deg} = D\,e_\text{rad}$, $D = \mathrm{diag}(180/\pi,
180/\pi, 180/\pi, c, c, c)$ and $c = 180 \cdot 3600/\pi$, it is $\bar S_\text{rad} = D^T D$: entries of about $3.3 \times 10^3$
for the angles and $4.3 \times 10^{10}$ for the biases. γ = 1/3 with S̄ = I in rad and rad/s (`S_bar="si"`) is a different, much
weaker, filter.
</details>

## References

- D. Simon, *Optimal State Estimation: Kalman, H∞, and Nonlinear Approaches*, Wiley, 2006: ch. 11, the H∞ filter as a game
  (his θ is the γ used here), and ch. 12, further H∞ topics. The paper's reference [8].
- J. S. Hu and C. H. Yang, "Second-order extended H∞ filter for nonlinear discrete-time systems using quadratic error matrix
  approximation", *IEEE Trans. Signal Processing* 59 (2011) 3110–3119: the source of Eqs. 10–15. The paper's [4].
- R. Banavar, *A game theoretic approach to linear dynamics estimation*, doctoral dissertation, University of Texas at Austin,
  1992; and X. Shen and L. Deng, "Game theory approach to discrete H∞ filter design", *IEEE Trans. Signal Processing* (1997)
  1092–1094. The paper's [1] and [6], where the game formulation comes from.
- B. Hassibi, A. H. Sayed and T. Kailath, *Indefinite-Quadratic Estimation and Control*, SIAM, 1999: the $\gamma_H^2$
  convention.
- R. R. Labbe, *Kalman and Bayesian Filters in Python* (2015–), whose style this notebook borrows.

Next: notebook 1 derives the CBERS-2 model, Eqs. 16–17; notebook 2 runs the three filters on it.
"""),
]
