"""Cells of notebooks/01_derivation.ipynb (written and executed by notebooks/build.py)."""

from common import md, code, SETUP

NAME = "01_derivation.ipynb"

CELLS = [
    md(r"""
# 1 · From Eqs. 16–17 to the filter's functions

This notebook follows the model of Silva, Kuga & Zanardi from the paper's equations to
the numeric functions the filters call. We go through the frames, the kinematics (Eq. 16), the discretisation, the sensor model (Eq. 17), the Jacobians and Hessians, and the two places where the paper's text
needed a decision: the sun-vector typo in Eq. 17 and the undefined $G_k$ in Eq. 13. A third decision came up along the way: the signs of Eq. 16.

**Units.** The state is $x = [\phi, \theta, \psi, \varepsilon_x, \varepsilon_y, \varepsilon_z]$, with the angles in deg and the
gyro biases in deg/h. The gyro outputs $g$ are in deg/s and $\omega_0$ is in rad/s. The symbolic model carries
the deg→rad and h→s factors itself, so the generated functions take the state in these
units.
"""),
    md(r"""
## For a reader who knows the EKF

The SOEHF is the EKF with three changes (Eqs. 10–15; notebook 0 builds each one up from a scalar example and shows the code):
1. **The gain and P are inflated.** The gain (10) and the P recursion (12) use $M_k = I - \gamma\bar S P_k + H_k^TR^{-1}H_kP_k$ instead of
   $I + H_k^TR^{-1}H_kP_k$. In information form each step is the Kalman update minus $\gamma\bar S$:
   $(P_kM_k^{-1})^{-1} = P_k^{-1} + H_k^TR^{-1}H_k - \gamma\bar S$. This inflates $P$ in the directions $\bar S$ weights, by more the
   larger $\gamma$ is, and Eq. 15 is the condition that the result is still positive definite: a $\gamma$ that makes it indefinite has
   no filter. The promise of Eq. 6 needs more: the a-priori condition $P_k^{-1} - \gamma\bar S > 0$ at every step, and a linear model
   (notebook 0, sections 2 and 3).
2. **Second-order corrections.** The predicted state and the residual (11) get the terms $\tfrac12\mathrm{tr}[\partial^2(\cdot)/\partial x^2\,\bar P]$.
3. **A quadratic-error matrix.** $\bar P$ (14) is a fading average of $P\lambda\lambda^TP$, driven by the multiplier $\lambda$ (13). In the
   game, $x - \hat x = P\lambda$ is the adversary's worst-case error, so $P\lambda\lambda^TP$ is its quadratic error: $\bar P$ plays the part
   that the covariance plays in a Gaussian second-order filter (notebook 0, section 3, derives both).

With $\gamma = 0$ and $\bar P \equiv 0$ it *is* the EKF, which `tests/test_filters.py` proves to 1e-10. γ has the inverse square of the
state's units (Eq. 15 subtracts $\gamma\bar S$ from $P^{-1}$), so with the state in deg and deg/h the paper's γ = 1/3 is in 1/deg² and
1/(deg/h)².

This notebook is about the other half of the paper: the CBERS-2 model that the three filters share (Eqs. 16–17) and its
Jacobians and Hessians, which the filters evaluate at every step. It also records the places where the printed equations needed a decision.
"""),
    SETUP,
    code("""
import sympy as sp
from ehf.apps import plots
from ehf.models import cbers2
from ehf.models.cbers2 import derivation as d
sp.init_printing()
"""),
    md(r"""
## Frames and sensors

Orbital frame: $x_o$ along the velocity, $z_o$ to nadir, $y_o = z_o \times x_o$ along the
negative orbit normal. The body attitude is the 3-2-1 rotation
$C = R_1(\phi) R_2(\theta) R_3(\psi)$ of the orbital frame. The IRES measure roll and pitch
directly. The two DSS measure the sun: Eq. 17's denominators are the sun vector's
projections on their boresights, $b_1 = (\cos 60°, 0, \cos 150°)$ for DSS1 and
$b_2 = (\sin 24°, 0, -\cos 24°)$ for DSS2 (its angle is offset by 24°). Both DSS look
towards zenith, tilted forward.
"""),
    code("""
plots.frames_figure()
plt.show()
"""),
    md(r"""
**What to notice:** both DSS boresights lie in the $x_o$–$z_o$ plane and point away from nadir, so a DSS sees the sun only in the part
of the orbit where the sun is above the satellite's horizon, forward of it. Notebook 0, section 8, reads these windows
from the shipped record and prints them. The IRES look at the Earth and measure all the time.
"""),
    md(r"""
## Eq. 16: the kinematics, printed and derived

The paper's Eq. 16, typed in as printed (angles converted to rad inside, rates in deg/s):
"""),
    code("""
printed = d.continuous_field("printed")[:3, :]
printed
"""),
    md(r"""
The exact Euler rates follow from the gyro rate minus the rotation of the orbital frame. That frame turns at $-\omega_0$ about $y_o$:

$$\dot\alpha = B(\phi, \theta)\,\big(g - \varepsilon - C(\phi,\theta,\psi)\,[0, -\omega_0, 0]^T\big).$$

Here $\alpha$ is the vector of Euler angles. Sympy expands this to first order in $\phi$ and $\theta$ and keeps $\psi$ exact, as Eq. 16 does
(rad and rad/s; $g_*$ stands for $g_* - \varepsilon_*$):
"""),
    code("""
d.derived_kinematics()
"""),
    md(r"""
The derived form and the printed one are not the same. Their difference (derived − printed, in deg/s):
"""),
    code("""
sp.simplify(d.continuous_field("derived") - d.continuous_field("printed"))[:3, :].T
"""),
    md(r"""
There are three differences:
- **$\dot\phi$:** the sign of $\omega_0 \sin\psi$.
- **$\dot\theta$:** the sign of $\phi(g_z - \varepsilon_z)$.
- **$\dot\psi$:** the orbital term of $\dot\psi$.

No right-handed 3-2-1 convention with these frames gives the printed form. The
frames are the ones under which the corrected Eq. 17 is the first-order sun vector. The
workbook therefore uses the **derived** form by default (`kinematics="derived"`) and keeps the printed one
as an option.

This matters. $\omega_0 \sin\psi$ is the roll–yaw coupling that makes yaw observable when the sun is not in
view: the Earth sensors see yaw through the roll rate. They cannot tell a yaw error from a roll-axis bias error
$\delta\varepsilon_x = 3600\,\omega_0\,\delta\psi$ (deg/h), which leaves the roll rate unchanged; that combination is what
Eq. 15 drains before the sun is seen (notebook 0, section 8, and notebook 3, section 2, show its eigenvector).
Notebook 2 shows what the wrong sign does to the bias estimates. `tests/test_data.py` shows that
the simulator's exact truth satisfies the derived form to second order and
violates the printed one at first order.
"""),
    md(r"""
## The discrete map, F and the Hessians

The filters need $x_{k+1} = f(x_k, u_k)$. One explicit Euler step over the sample interval
$\Delta t$ is enough: at 2 Hz the body turns by a small angle per step (printed below). $F = \partial f/\partial x$ and the
Hessians are those of this discrete map. These are the first three rows of $F$:
"""),
    code("""
print(f"at 2 Hz the orbital frame, which the body follows, turns ω₀Δt = {np.degrees(cbers2.OMEGA0 * 0.5):.3f}° per step")
ex = d.expressions()
ex["F"][:3, :]
"""),
    md(r"""
$H = \partial h/\partial x$ is long in general: the generated code has it in full. At zero attitude it shows what each
sensor sees. The IRES rows pick out roll and pitch. The DSS rows depend on the sun vector $S_0$ alone, so their
sensitivity to each angle changes along the orbit:
"""),
    code("""
ex["H"].subs({d.phi: 0, d.theta: 0, d.psi: 0}).applyfunc(sp.simplify)
"""),
    md(r"""
The second-order terms of the SOEHF use $\partial^2 f_i/\partial x^2$ and $\partial^2 h_i/\partial x^2$. Most of their entries are zero:
- **$f$:** the biases enter linearly, so only the products $\theta\varepsilon_z$, $\phi\varepsilon_z$, $\phi\varepsilon_y$ and the $\sin/\cos\psi$ terms are curved.
- **$h$:** the IRES rows are linear. The DSS rows are curved in all three angles and not at all in the biases.
"""),
    code("""
plots.hessian_sparsity(ex["f_hessians"], ex["h_hessians"])
plt.show()
print("non-zero Hessian entries of f:", [sum(e != 0 for e in m) for m in ex["f_hessians"]])
print("non-zero Hessian entries of h:", [sum(e != 0 for e in m) for m in ex["h_hessians"]])
"""),
    md(r"""
**What to notice:** the bias rows and columns are almost empty. The second-order terms of the SOEHF can only act through the
angles, and the IRES rows of $h$ (the last two) contribute nothing at all.
"""),
    md(r"""
Their size is what decides whether second order can matter. Each term $\tfrac12 \mathrm{tr}[\partial^2 f_i/\partial x^2\,\bar P]$ is a
Hessian entry times a quadratic error $\bar P$. The largest $f$-Hessian entry, in deg and deg/h units,
at a typical state:
"""),
    code("""
m = cbers2.model()
x = np.array([0.1, -0.1, 0.2, 5.76, 4.64, 2.68])
u = np.array([0.0016, -0.0584, 0.0008])
s = np.array([0.6, -0.383, -0.703]); s /= np.linalg.norm(s)
print(f"max |d2f/dx2| = {np.abs(m.f_hessians(x, u, 0.5)).max():.2e}")
print(f"max |d2h/dx2| = {np.abs(m.h_hessians(x, s)).max():.2e}  (deg per deg^2)")
"""),
    md(r"""
## Eq. 17: the sun-vector typo

The paper prints the third component of the body sun vector as $S_{0z} - \phi S_{0y} - \theta S_{0z}$.
A first-order rotation gives $+\theta S_{0x}$. The two forms differ by $\theta(S_{0x} + S_{0z})$:
"""),
    code("""
sp.simplify(d.sun_vector_body("corrected") - d.sun_vector_body("printed")).T
"""),
    md(r"""
The difference is zero at $\theta = 0$ and grows with pitch. This is what it does to the DSS readings for the sun vector
in the middle of the shipped record's sun window (both DSS see the sun). Eq. 17 uses arctan, not atan2, so a reading is defined only
up to 180°; the differences are wrapped to ±90°. (At the edge of DSS2's field of view its denominator crosses zero and the reading
jumps by 180°, a step that would flatten the curves.)
"""),
    code("""
from ehf import data
record = data.load(data.shipped())
both = record[record["dss1"].notna() & record["dss2"].notna()]
middle = both.iloc[len(both) // 2]
s = middle[["s0x", "s0y", "s0z"]].to_numpy(dtype=float)
mc, mp = cbers2.model(dss="corrected"), cbers2.model(dss="printed")
thetas = np.linspace(-2, 2, 81)
diff = np.array([mc.h([0, t, 0, 0, 0, 0], s)[:2] - mp.h([0, t, 0, 0, 0, 0], s)[:2] for t in thetas])
diff = (diff + 90.0) % 180.0 - 90.0          # arctan's readings are defined up to 180 deg
fig, ax = plt.subplots(figsize=(6, 3), constrained_layout=True)
ax.plot(thetas, diff[:, 0], label="DSS1"); ax.plot(thetas, diff[:, 1], label="DSS2")
noise = cbers2.NOISE["dss_sigma"]
ax.axhspan(-noise, noise, color="0.9", label=f"± DSS noise ({noise}°)")
ax.set(xlabel="pitch θ [deg]", ylabel="corrected − printed [deg]",
       title=f"Eq. 17 typo: effect on the DSS angles (sun vector at {middle['t'] / 60:.0f} min)")
ax.legend(fontsize=8); plots.add_footer(fig, "record default · ehf.models.cbers2.model, dss corrected vs printed"); plt.show()
print(f"at θ = 1°: DSS1 differs by {diff[60, 0]:.4f}°, DSS2 by {diff[60, 1]:.4f}° (DSS noise {noise}°)")
above = [np.abs(thetas[np.abs(diff[:, i]) > noise]).min() for i in range(2)]
print(f"the difference exceeds the DSS noise from |θ| = {above[0]:.2f}° (DSS1) and {above[1]:.2f}° (DSS2) on this grid")
"""),
    md(r"""
**What to notice:** both lines pass through zero almost straight, with opposite signs: the typo is a first-order error in pitch. Beyond the
pitch printed above it is larger than the DSS noise (the grey band), and the filter must absorb it somewhere.
"""),
    md(r"""
## $G_k$ in Eq. 13

Eq. 13 updates the Lagrange multiplier $\lambda_k$ with a matrix $G_k$ that the paper never defines.
Our reading is that Eq. 13 is the Tikhonov-regularised (weight $\xi$) solution of the costate recursion
$F_k^T\lambda_{k+1} = G_k\lambda_k - H_k^T R^{-1}\tilde y_k$. The game's stationarity conditions with
$x - \hat x = P\lambda$ give exactly $M_k\lambda_k = F_k^T\lambda_{k+1} + H_k^TR^{-1}\tilde y_k$, so $G_k = M_k$ (notebook 0, section 3,
derives it step by step). That condition is also why Eq. 14 builds $\bar P$ from $P\lambda\lambda^TP$.
The filters use `G="M"` by default, and `G="I"` is the alternative (`Options(G="I")`, or `--G I` on the command line; the explorer of
notebook 3 has no control for it). `tests/test_filters.py` checks that the choice changes the estimate. On the shipped record, at a γ
where Eq. 15 holds throughout, the change is small:
"""),
    code("""
from ehf.runs.options import Options
from ehf.runs.pipeline import arrays, run_arrays
a = arrays(record)
runs = {G: run_arrays(a, "soehf", Options(gamma=1e-3, G=G)) for G in ("M", "I")}
gap = np.abs(runs["M"].x - runs["I"].x).max(axis=0)
print("largest difference G = M vs G = I along the run:",
      {name: float(f"{v:.2g}") for name, v in zip(cbers2.STATE, gap)}, "(deg, deg/h)")
"""),
    md(r"""
**What to notice:** G only enters through the multiplier λ, which only shapes $\bar P$, which only enters through the second-order
terms; notebook 0 (section 9) shows how small those are on these data, so the choice of G is nearly invisible in the estimates.

## What the package runs

CBERS-2 is declared as any model is (`derivation.declaration`, the same `ehf.models.declare` that
notebook 6 uses for a model of your own): the expressions above, with each state's unit, each
measurement's noise and the orbital rate as a constant. From the declaration, sympy writes every
expression into `ehf/models/cbers2/_generated_<kinematics>_<dss>.py` (one file per variant), after
common-subexpression elimination, as plain functions that fill preallocated arrays. Importing them
needs no sympy, and a test regenerates the files and fails on any difference. `ehf.filters.fast`
compiles the same functions with numba into the record loop of the variant a run uses. The start
of the generated Jacobian F:
"""),
    code("""
import inspect
generated = cbers2.model().generated
print("\\n".join(inspect.getsource(generated.F).splitlines()[:12]))
"""),
]
