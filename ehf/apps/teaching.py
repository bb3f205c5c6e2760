"""The computations and figures of the H-infinity primer (``notebooks/00_hinf_primer.ipynb``).

Every filter run here goes through the package's own filters (:mod:`ehf.filters`, the
reference engine, on the models of :mod:`ehf.models.examples` or :mod:`ehf.models.cbers2`), so what the
primer shows is what the workbook runs. The notebook shows the filter's code; the plotting
code lives here, out of the reading path.

The scalar examples are chosen so that the answers can be written down by hand:

* :func:`scalar_game`: one step of the game of Eq. 9 for a scalar state, where the
  adversary's payoff is a parabola in the true state whose curvature is minus the Eq. 15
  quantity ``1/p + 1/r - gamma s``;
* :func:`information_run`: a constant observed with gaps, ``Q = 0``, where Eq. 12 in
  information form is ``P_k+1^-1 = P_k^-1 + h^2/r - gamma s`` exactly, so the step at which
  Eq. 15 fails can be predicted before the filter runs;
* :func:`step_response`: a random walk with an unmodelled jump, where gamma trades recovery
  time against the noise the estimate lets through.
"""

from __future__ import annotations

import inspect
from fractions import Fraction

import numpy as np
import pandas as pd

from ehf import data
from ehf.core import recursion
from ehf.models.examples import Linear
from ehf.filters.extended import EHF, EKF
from ehf.apps.plots import COLORS, LABELS, add_footer
from ehf.core.recursion import FilterError

#: Footer of every primer figure.
FOOTER = "ehf primer · notebooks/00_hinf_primer.ipynb"


def _figure(ncols=1, width=5.2, height=3.0):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False,
                             constrained_layout=True)
    return fig, axes[0]


def interactive(plot, **sliders):
    """``ipywidgets.interactive`` over ``plot`` with only ``sliders`` as its controls.

    ``interactive`` itself would make a control of every argument with a default, and would show
    a returned figure a second time; here the other arguments keep their defaults and the
    figure is shown once, by the inline backend.
    """
    import ipywidgets

    def draw(**values):
        plot(**values)

    return ipywidgets.interactive(draw, **sliders)


# ----------------------------------------------------------------------------- one step of the game

def scalar_game(p, r, gamma, s=1.0, xhat0=0.0, y=1.0):
    """The first step of the paper's game (Eq. 9) for a scalar state, ``F = H = 1``, ``Q = 0``.

    The paper's estimate at step k is made *before* ``y_k`` (the predictor form). So the
    ``k = 0`` error term uses the prior ``xhat0``, which no measurement can change: with the
    initial error ``e0 = x - xhat0`` and the measurement noise ``v0 = y - x``, that term of
    gamma times Eq. 9 is ``(gamma s - 1/p) e0^2 - v0^2 / r``. The adversary's best ``v0`` is 0,
    and ``e0`` is then bounded only while the *a-priori condition* ``1/p - gamma s > 0`` holds.
    ``y`` is used for the next estimate, ``xhat1``: the minimiser over ``xhat1`` of the worst
    case of the two-step cost is ``xhat0 + K (y - xhat0)`` with ``K = (1/r) / (1/p + 1/r -
    gamma s)`` (Eqs. 10-11), which exists while Eq. 15, ``1/p + 1/r - gamma s > 0``, holds.

    Parameters
    ----------
    p, r : float
        Prior weight P_0 and measurement weight R, > 0.
    gamma, s : float
        Performance parameter and error weight S_bar, >= 0.
    xhat0, y : float
        Prior estimate and measurement.

    Returns
    -------
    dict
        ``prior`` (``1/p - gamma s``), ``eq15`` (``1/p + 1/r - gamma s``), ``gamma_prior``
        and ``gamma_eq15`` (the gamma at which each reaches 0), ``xhat`` (the next estimate
        ``xhat1``, NaN where Eq. 15 fails), ``kalman`` (``xhat1`` at gamma = 0), ``J_max``
        (the worst energy ratio of the one-step game, ``p s``: the k = 0 term alone),
        ``bound`` (``1/gamma``) and ``payoff(e0)`` (gamma times the k = 0 term at ``v0 = 0``).
    """
    if not (p > 0 and r > 0 and gamma >= 0 and s >= 0):
        raise ValueError("p and r must be > 0, gamma and s >= 0")
    prior = 1.0 / p - gamma * s
    eq15 = prior + 1.0 / r
    return dict(prior=prior, eq15=eq15,
                gamma_prior=np.inf if s == 0 else 1.0 / (p * s),
                gamma_eq15=np.inf if s == 0 else (1.0 / p + 1.0 / r) / s,
                xhat=xhat0 + (y - xhat0) / (r * eq15) if eq15 > 0 else np.nan,
                kalman=xhat0 + (y - xhat0) / (r * (1.0 / p + 1.0 / r)),
                J_max=p * s, bound=np.inf if gamma == 0 else 1.0 / gamma,
                payoff=lambda e0: (gamma * s - 1.0 / p) * np.asarray(e0, dtype=float) ** 2)


def two_step_worst(xhat1, p, r, gamma, s=1.0, xhat0=0.0, y=1.0):
    """Worst case over the true ``x`` of gamma times the two-step cost, for a given ``xhat1``.

    ``gamma s (x - xhat0)^2 + gamma s (x - xhat1)^2 - (x - xhat0)^2 / p - (y - x)^2 / r``
    (``F = H = 1``, ``Q = 0``, so ``x_1 = x_0 = x``; ``v_1`` reaches no error and is 0). Its
    curvature in ``x`` is ``-2 (eq15 - gamma s)``, ``eq15 - gamma s`` being the a-priori
    condition at step 1; where that is not positive the worst case is ``inf``.
    """
    xhat1 = np.asarray(xhat1, dtype=float)
    a = 1.0 / p + 1.0 / r - 2.0 * gamma * s          # minus half the curvature in x
    if a <= 0:
        return np.full(xhat1.shape, np.inf)
    # the payoff is -a x^2 + 2 b x + c in the shifted x - xhat0
    d1, dy = xhat1 - xhat0, y - xhat0
    b = dy / r - gamma * s * d1
    c = gamma * s * d1 ** 2 - dy ** 2 / r
    return c + b ** 2 / a


def scalar_game_table(gammas, p=1.0, r=1.0, s=1.0, y=1.0):
    """The first step of the game at each gamma, with the package's EHF and the exact worst case.

    For each gamma: the a-priori and Eq. 15 values, the next estimate from the formula of
    :func:`scalar_game` and from one step of :class:`ehf.filters.EHF` (``infeasible="raise"``;
    NaN where it stops), and the exact worst case ``J_max`` of the one-step game from
    :func:`ehf.studies.guarantee.adversarial_disturbances` against the bound ``1/gamma``.

    Returns
    -------
    pandas.DataFrame
    """
    from ehf.studies.guarantee import adversarial_disturbances
    rows = []
    for g in gammas:
        game = scalar_game(p, r, g, s, 0.0, y)
        model = Linear(np.eye(1), np.eye(1))
        f = EHF(model, [0.0], [[p]], [[0.0]], [[r]], gamma=g, S_bar=[[s]],
                infeasible="raise", gate=np.inf)
        try:
            f.step(np.array([y]))
            package = float(f.x[0])
        except FilterError:
            package = np.nan
        if game["eq15"] > 0:
            wc = adversarial_disturbances([[1.0]], [[1.0]], [[0.0]], [[r]], [[p]], g, 1,
                                          S_bar=[[s]], starts=1, iterations=2)
            J = wc.J_max
        else:
            J = np.nan                      # the filter cannot run: there is nothing to score
        rows.append(dict(gamma=float(g), a_priori=game["prior"], eq15=game["eq15"],
                         xhat1=game["xhat"], xhat1_package=package, J_max=J,
                         bound=game["bound"]))
    return pd.DataFrame(rows)


def plot_scalar_game(gamma, p=1.0, r=1.0, s=1.0, y=1.0):
    """Left: the adversary's k = 0 payoff against the initial error. Right: the next estimate
    against gamma, with the ranges where the promise holds, where only Eq. 15 holds, and
    where the filter cannot run."""
    g = scalar_game(p, r, gamma, s, 0.0, y)
    fig, (left, right) = _figure(2, 4.6, 3.1)
    e0 = np.linspace(-3, 3, 301)
    color = COLORS["ehf"] if g["prior"] > 0 else "black"
    left.plot(e0, g["payoff"](e0), color=COLORS["ehf"])
    left.axhline(0, color="black", lw=0.6)
    verdict = ("bounded: the adversary's best e₀ is 0" if g["prior"] > 0 else
               "unbounded: a large e₀ wins")
    left.set(xlabel="initial error e₀ = x₀ − x̂₀ [state unit]",
             ylabel="γ × k = 0 term of Eq. 9, v₀ = 0 [1]", ylim=(-10, 10),
             title=f"1/p − γs = {g['prior']:.2f}: {verdict}")
    left.title.set_fontsize(8)
    right.axvspan(0, g["gamma_prior"], color="#d9f0d3", zorder=0,
                  label="a-priori condition holds: J < 1/γ")
    right.axvspan(g["gamma_prior"], g["gamma_eq15"], color="#fee0b6", zorder=0,
                  label="only Eq. 15 holds: runs, no promise")
    right.axvspan(g["gamma_eq15"], 3.0, color="0.85", zorder=0,
                  label="Eq. 15 fails: the filter stops")
    gg = np.linspace(0, g["gamma_eq15"] * 0.995, 300)
    right.plot(gg, [scalar_game(p, r, v, s, 0.0, y)["xhat"] for v in gg], color=COLORS["ehf"],
               label="next estimate x̂₁ (Eqs. 10–11)")
    if np.isfinite(g["xhat"]):
        right.plot([gamma], [g["xhat"]], "o", color=color)
    right.axvline(gamma, color="black", lw=0.8, ls=":")
    right.set(xlabel="γ [1/state unit²]", ylabel="x̂₁ [state unit]", xlim=(0, 3), ylim=(0, 5),
              title=f"γ = {gamma:.3g}: x̂₁ = {g['xhat']:.3g}")
    right.title.set_fontsize(8)
    right.legend(fontsize=6.5, loc="upper left")
    add_footer(fig, f"{FOOTER} · p = {p:g}, r = {r:g}, s = {s:g}, y = {y:g}, x̂₀ = 0, F = H = 1, "
                    f"Q = 0, γ = {gamma:.3g}")
    return fig


def check_answer(name, yours, truth, rel=1e-3):
    """A sentence for an exercise's check cell: ``yours`` against the package's ``truth``.

    ``None`` (no answer yet) gives the package's value; otherwise right or wrong, within
    ``rel`` (relative).
    """
    if yours is None:
        return f"{name}: no answer yet; the package gives {truth:.4g}"
    ok = np.isclose(float(yours), float(truth), rtol=rel, atol=0.0)
    return (f"{name}: your {float(yours):.4g} is right" if ok else
            f"{name}: your {float(yours):.4g} is not right; the package gives {truth:.4g}")


def check_scalar_step(P1, K, cases=20, seed=21):
    """The primer's derivation exercise: test formulas ``P1(p, r, q, gamma, s)`` and
    ``K(p, r, gamma, s)`` for the scalar Eqs. 12 and 10 (``F = H = 1``) against
    :func:`ehf_step` on random values where Eq. 15 holds; a sentence saying how many match.
    Formulas that return ``None`` are not tested yet.
    """
    rng = np.random.default_rng(seed)
    one, tested, right = np.eye(1), 0, 0
    for _ in range(cases):
        p, r, q, s = rng.uniform(0.1, 3.0, 4)
        gamma = rng.uniform(0, 0.9) * (1 / p + 1 / r) / s          # Eq. 15 holds
        x_next, P_next, _, _ = ehf_step(np.zeros(1), p * one, np.ones(1), np.zeros(1), one,
                                        np.zeros(1), one, q * one, r * one, gamma, s * one)
        mine = (P1(p, r, q, gamma, s), K(p, r, gamma, s))
        if mine[0] is None or mine[1] is None:
            continue
        tested += 1
        # x_next = K y with xhat_0 = 0 and y = 1
        right += bool(np.isclose(mine[0], P_next[0, 0], rtol=1e-9)
                      and np.isclose(mine[1], x_next[0], rtol=1e-9))
    if tested == 0:
        return "no formulas yet: fill in my_P1 and my_K"
    return f"your formulas match T.ehf_step in {right} of {tested} cases"


# ----------------------------------------------------------------------------- the teaching step

def ehf_step(x, P, y, fx, F, hx, H, Q, R, gamma, S_bar):
    """One step of the first-order EHF, Eqs. 10-12 and 15, in plain numpy.

    The form to read and type; :func:`ehf.core.recursion.step` computes the same with Cholesky
    factors, missing rows, policies and the second-order terms (``tests/test_teaching.py``
    holds the two equal). ``fx, F, hx, H`` are ``f(x), F, h(x), H`` at ``x``.

    Returns
    -------
    x_next, P_next : ndarray
        The predicted estimate and matrix of the next step.
    x_post : ndarray
        The filtered estimate ``x + K (y - h(x))`` (the one the workbook reports).
    prior_ok : bool
        Whether the a-priori condition ``P^-1 - gamma S_bar > 0`` held at this step.
    """
    n = len(x)
    R_inv = np.linalg.inv(R)
    E = np.linalg.inv(P) - gamma * S_bar + H.T @ R_inv @ H           # the matrix of Eq. 15
    if np.linalg.eigvalsh(E).min() <= 0:
        raise ValueError("Eq. 15 fails: the adversary's payoff has no maximum at this gamma")
    M = np.eye(n) - gamma * S_bar @ P + H.T @ R_inv @ H @ P           # M_k = E_k P_k
    K = P @ np.linalg.inv(M) @ H.T @ R_inv                            # (10)
    x_next = fx + F @ K @ (y - hx)                                    # (11)
    P_next = F @ P @ np.linalg.inv(M) @ F.T + Q                       # (12)
    prior_ok = np.linalg.eigvalsh(np.linalg.inv(P) - gamma * S_bar).min() > 0
    return x_next, P_next, x + K @ (y - hx), prior_ok


# ----------------------------------------------------------------------------- information form

def information_run(gamma, p0=1.0, r=4.0, s=1.0, N=100, outage=(20, 60)):
    """A constant observed directly (``F = H = 1``, ``Q = 0``) except during ``outage``.

    With ``Q = 0``, Eq. 12 in information form is exactly
    ``P_k+1^-1 = P_k^-1 + a_k - gamma s`` with ``a_k = 1/r`` on measured steps and 0 in the
    outage, and Eq. 15 at step k is ``P_k+1^-1 > 0``. The failure step is predicted from
    that sum and then observed by running the package's EHF with ``infeasible="raise"``.

    Returns
    -------
    dict
        ``predicted`` (N + 1,) information ``P_k^-1`` from the sum, ``observed`` (up to N,)
        ``1 / P_k`` read from the filter before each step, ``measured`` (N,) bool,
        ``predicted_failure`` and ``observed_failure`` (step index, or None),
        ``exact_failure`` (the same prediction in exact fractions of the decimal inputs) and
        ``exact_smallest`` (the smallest exact information ``P_k+1^-1`` up to that step, a
        ``Fraction``: 0 means the example sits on the edge).
    """
    measured = np.ones(N, dtype=bool)
    measured[outage[0]:outage[1]] = False
    gain = np.where(measured, 1.0 / r, 0.0) - gamma * s
    predicted = 1.0 / p0 + np.concatenate([[0.0], np.cumsum(gain)])
    bad = np.flatnonzero(predicted[1:] <= 0)
    predicted_failure = int(bad[0]) if bad.size else None
    # the same sum in exact arithmetic: where it lands on 0 exactly, rounding decides the
    # float prediction and the filter, and the example would teach nothing
    info, exact_failure, smallest = 1 / Fraction(str(p0)), None, None
    for k in range(N):
        info += (1 / Fraction(str(r)) if measured[k] else 0) - Fraction(str(gamma)) * Fraction(str(s))
        smallest = info if smallest is None else min(smallest, info)
        if info <= 0:
            exact_failure = k
            break
    ys = np.where(measured, 1.0, np.nan)[:, None]
    model = Linear(np.eye(1), np.eye(1))
    if gamma == 0:
        f = EKF(model, [0.0], [[p0]], [[0.0]], [[r]], gate=np.inf)
    else:
        f = EHF(model, [0.0], [[p0]], [[0.0]], [[r]], gamma=gamma, S_bar=[[s]],
                infeasible="raise", gate=np.inf)
    observed, observed_failure = [], None
    for k in range(N):
        observed.append(1.0 / f.P[0, 0])
        try:
            f.step(ys[k])
        except FilterError as exc:
            observed_failure = exc.step
            break
    return dict(predicted=predicted, observed=np.array(observed), measured=measured,
                predicted_failure=predicted_failure, observed_failure=observed_failure,
                exact_failure=exact_failure, exact_smallest=smallest)


def outage_stop(gamma, q=0.0, p0=1.0, r=4.0, s=1.0, N=100, outage=(20, 60)):
    """The step at which the package's EHF stops (Eq. 15 fails) on :func:`information_run`'s
    record when the constant becomes a random walk with process weight ``q`` (None: it ran
    to the end). With ``q = 0`` it is ``information_run(...)["observed_failure"]``."""
    measured = np.ones(N, dtype=bool)
    measured[outage[0]:outage[1]] = False
    f = EHF(Linear(np.eye(1), np.eye(1)), [0.0], [[p0]], [[q]], [[r]], gamma=gamma,
            S_bar=[[s]], infeasible="raise", gate=np.inf)
    for k in range(N):
        try:
            f.step(np.array([1.0 if measured[k] else np.nan]))
        except FilterError as exc:
            return exc.step
    return None


def plot_information(gamma, p0=1.0, r=4.0, s=1.0, N=100, outage=(20, 60)):
    """Information ``P_k^-1`` along :func:`information_run`, predicted and observed."""
    run = information_run(gamma, p0, r, s, N, outage)
    fig, (ax,) = _figure(1, 7.0, 3.0)
    ax.axvspan(*outage, color="0.9", label="no measurement")
    ax.plot(np.arange(N + 1), run["predicted"], color="0.4", lw=1,
            label="predicted: P₀⁻¹ + Σ (h²/r − γs)")
    ax.plot(np.arange(len(run["observed"])), run["observed"], ".", ms=3,
            color=COLORS["ehf"], label="observed: 1/P of the EHF")
    ax.axhline(0, color="black", lw=0.8)
    if run["predicted_failure"] is not None:
        ax.axvline(run["predicted_failure"], color="0.4", ls="--", lw=1,
                   label=f"Eq. 15 fails (predicted): step {run['predicted_failure']}")
    if run["observed_failure"] is not None:
        ax.plot([run["observed_failure"]], [0], "x", color=COLORS["ehf"], ms=9, mew=2,
                label=f"the filter stops: step {run['observed_failure']}")
    top = max(1.0 / p0 + N / r, 1.0)
    ax.set(xlabel="step k", ylabel="information P_k⁻¹ [1/state unit²]", xlim=(0, N),
           ylim=(-0.1 * top, top), title=f"γ = {gamma:.3g}: each measured step adds "
           f"{1 / r - gamma * s:+.3g}, each step without adds {-gamma * s:+.3g}")
    ax.legend(fontsize=7, loc="upper right")
    add_footer(fig, f"{FOOTER} · F = H = 1, Q = 0, P₀ = {p0:g}, r = {r:g}, s = {s:g}")
    return fig


# ----------------------------------------------------------------------------- what gamma buys

def steady_P(gamma, q, r, s=1.0, iterations=20000):
    """Steady state of Eq. 12 for the scalar random walk ``F = H = 1``: the P each filter settles to."""
    P = q + r
    for _ in range(iterations):
        P_next = 1.0 / (1.0 / P + 1.0 / r - gamma * s) + q
        if abs(P_next - P) <= 1e-15 * P:
            break
        P = P_next
    return P


def _walk_filter(gamma, q, r, s):
    P0 = steady_P(gamma, q, r, s)
    model = Linear(np.eye(1), np.eye(1))
    if gamma == 0:
        return EKF(model, [0.0], [[P0]], [[q]], [[r]], gate=np.inf)
    return EHF(model, [0.0], [[P0]], [[q]], [[r]], gamma=gamma, S_bar=[[s]],
               infeasible="raise", gate=np.inf)


def step_response(gammas, q=1e-3, r=1.0, s=1.0, N=300, k_step=100, size=1.0, seed=1,
                  settle=0.1):
    """What gamma buys on a random walk ``x_k+1 = x_k + w_k``, ``y_k = x_k + v_k``.

    Each filter starts at its own steady state (:func:`steady_P`). Two runs per gamma, both
    through the package's filters (the filtered estimate ``x_post``):

    * **recovery**: a jump of ``size`` in the true state at step ``k_step``, no noise (the
      filters are linear, so the jump's effect and the noise's add up); the steps after the
      jump until the error stays below ``settle * size``;
    * **noise**: the standard deviation of the estimation error with noise of variance r and
      no jump (``seed``; after the first ``k_step`` steps), in state units.

    Returns
    -------
    pandas.DataFrame
        One row per gamma: ``gamma``, ``steady_P``, ``gain`` (steady ``K``),
        ``recovery_steps``, ``noise_std``.
    """
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, np.sqrt(r), N)
    jump = np.where(np.arange(N) >= k_step, size, 0.0)
    rows = []
    for g in gammas:
        P = steady_P(g, q, r, s)
        e_jump = jump - _walk_filter(g, q, r, s).run(jump[:, None]).x[:, 0]
        e_noise = -_walk_filter(g, q, r, s).run(noise[:, None]).x[:, 0]
        outside = np.flatnonzero(np.abs(e_jump[k_step:]) >= settle * size)
        rows.append(dict(gamma=float(g), steady_P=P,
                         gain=1.0 / (1.0 + r / P - g * s * r),
                         recovery_steps=int(outside[-1] + 1) if outside.size else 0,
                         noise_std=float(np.std(e_noise[k_step:]))))
    return pd.DataFrame(rows)


def plot_step_response(gammas, q=1e-3, r=1.0, s=1.0, N=300, k_step=100, size=1.0, seed=1):
    """Estimates of the random walk with a jump and noise, one line per gamma, and the trade-off."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, np.sqrt(r), N)
    truth = np.where(np.arange(N) >= k_step, size, 0.0)
    table = step_response(gammas, q, r, s, N, k_step, size, seed)
    fig, (left, right) = _figure(2, 4.8, 3.2)
    left.plot(truth, color=COLORS["truth"], lw=1.2, label="truth (jump at step "
              f"{k_step})")
    # viridis up to 0.8 only: its yellow end is invisible on white
    cmap = __import__("matplotlib").colormaps["viridis"]
    for i, g in enumerate(gammas):
        x = _walk_filter(g, q, r, s).run((truth + noise)[:, None]).x[:, 0]
        left.plot(x, color=cmap(0.8 * i / max(1, len(gammas) - 1)), lw=0.9,
                  label=f"γ = {g:g}" + (" (Kalman)" if g == 0 else ""))
    left.set(xlabel="step k", ylabel="estimate [state unit]", ylim=(-0.6, 1.6),
             title="one noisy record with an unmodelled jump")
    left.legend(fontsize=7, loc="upper left")
    for i, row in table.iterrows():
        right.plot(row["recovery_steps"], row["noise_std"], "o",
                   color=cmap(0.8 * i / max(1, len(gammas) - 1)))
        right.annotate(f"γ = {row['gamma']:g}", (row["recovery_steps"], row["noise_std"]),
                       textcoords="offset points", xytext=(5, 3), fontsize=8)
    right.set(xlabel=f"steps to recover to {int(10)} % of the jump", ylabel="error std "
              "from noise [state unit]", title="the trade: speed against noise")
    right.set_xlim(0, 1.3 * table["recovery_steps"].max())
    add_footer(fig, f"{FOOTER} · F = H = 1, q = {q:g}, r = {r:g}, s = {s:g}, seed {seed}")
    return fig


# ----------------------------------------------------------------------------- the code shown

def source(*functions):
    """The source code of ``functions``, one after another (for the notebook to print)."""
    return "\n".join(inspect.getsource(f) for f in functions)


def step_core():
    """The lines of :func:`ehf.core.recursion.step` from the information matrix to Eq. 12: the
    part that makes the step an EKF, an EHF or a SOEHF step, with its equation numbers."""
    lines = inspect.getsource(recursion.step).splitlines()
    start = next(i for i, line in enumerate(lines) if "P_inv = spd_inverse_from_factor" in line)
    stop = next(i for i, line in enumerate(lines) if "P_next = predicted_matrix" in line)
    return "\n".join(line[4:] for line in lines[start:stop + 1])


# ----------------------------------------------------------------------------- CBERS-2

def sensor_windows(record, columns=("dss1", "dss2")):
    """The intervals (in minutes from the record's start) in which each sensor reads, as
    ``(name, start_min, end_min)`` rows (:func:`ehf.data.sensor_windows`).

    Returns
    -------
    list of (name, start_min, end_min)
    """
    return [(c, a, b) for c, spans in data.sensor_windows(record, columns).items()
            for a, b in spans]


def shade_windows(ax, windows, colors=("#fdd49e", "#c6dbef")):
    """Shade the sensor windows of :func:`sensor_windows` on ``ax`` (x in minutes).

    Full-height, translucent bands (where both sensors see the sun they overlap), named in the
    legend: a band of part of the height would read as a range of the y-axis.
    """
    names = list(dict.fromkeys(w[0] for w in windows))
    labelled = set()
    for name, a, b in windows:
        i = names.index(name)
        label = None if name in labelled else f"{name.upper()} sees the sun"
        if i % 2 == 0:      # filled, and the next sensor hatched, so that an overlap shows both
            ax.axvspan(a, b, facecolor=colors[i % len(colors)], alpha=0.6, lw=0, zorder=0,
                       label=label)
        else:
            ax.axvspan(a, b, facecolor="none", edgecolor="#6baed6", hatch="///", lw=0,
                       zorder=0, label=label)
        labelled.add(name)


def eq15_along_run(record, options, gamma=0.0, stop_ok=False):
    """Per-step largest gamma of Eq. 15 along a CBERS-2 run of the EHF at ``gamma``.

    ``gamma_max[k]`` is the largest gamma that Eq. 15 allows at step k given that run's
    ``P_k``. At ``gamma = 0`` the P is the EKF's. The run uses ``infeasible="raise"``: where Eq. 15 fails the run stops, with a
    FilterError, or, with ``stop_ok``, the table ends there (NaN after; ``gamma_max`` of the
    failing step is the one the error reports) and ``table.attrs["stopped"]`` is its index.

    Returns
    -------
    pandas.DataFrame
        ``minutes`` and ``gamma_max`` per step.
    """
    from ehf.filters.extended import step as filter_step
    from ehf.runs.pipeline import arrays
    a = arrays(record)
    if np.any(a.substeps != 1):
        raise ValueError("eq15_along_run steps records without gaps only")
    opts = options.replace(gamma=float(gamma), infeasible="raise")
    params = opts.parameters("ehf", dt=a.dt_nominal)
    state, model = opts.initial_state(), opts.model()
    gamma_max = np.empty(len(a.t))
    stopped = None
    for k in range(len(a.t)):
        try:
            out = filter_step(model, params, state, a.y[k], (a.u[k], a.dt[k]), (a.s[k],),
                              a.q_scale[k])
        except FilterError:
            if not stop_ok:
                raise
            gamma_max[k:] = np.nan
            probe = options.replace(gamma=0.0, infeasible="raise").parameters("ehf", a.dt_nominal)
            gamma_max[k] = filter_step(model, probe, state, a.y[k], (a.u[k], a.dt[k]),
                                       (a.s[k],), a.q_scale[k])[5]
            stopped = k
            break
        state, gamma_max[k] = out[0], out[5]
    table = pd.DataFrame(dict(minutes=(a.t - a.t[0]) / 60.0, gamma_max=gamma_max))
    table.attrs["stopped"] = stopped
    return table


def weakest_direction(record, options, steps):
    """The direction the measurements inform least, along a CBERS-2 EKF run (reference engine).

    At each of ``steps``: the smallest eigenvalue of ``P_k^-1 + H_k^T R^-1 H_k`` (the Eq. 15
    matrix at gamma = 0, over the rows that measure at step k), its unit eigenvector (sign
    chosen so that its largest component is positive) and the EKF's ``P_k`` of yaw. With
    S_bar = I the per-step largest gamma of Eq. 15 is that eigenvalue, so this is the
    direction in which gamma drains the information.

    Returns
    -------
    pandas.DataFrame
        One row per step: ``minutes``, ``rows`` (how many measure), ``min_eig``
        [1/deg², 1/(deg/h)²], the eigenvector's components ``phi .. eps_z`` and ``P_psi``
        [deg²].
    """
    from ehf.models.cbers2 import STATE
    from ehf.filters.extended import step as filter_step
    from ehf.runs.pipeline import arrays
    a = arrays(record)
    if np.any(a.substeps != 1):
        raise ValueError("weakest_direction steps records without gaps only")
    params = options.parameters("ekf", dt=a.dt_nominal)
    state, model = options.initial_state(), options.model()
    wanted, rows = set(int(k) for k in steps), []
    for k in range(max(wanted) + 1):
        if k in wanted:
            present = ~np.isnan(a.y[k])
            H = model.H(state.x, a.s[k])[present]
            R = params.R[np.ix_(present, present)]
            info = np.linalg.inv(state.P) + H.T @ np.linalg.inv(R) @ H
            values, vectors = np.linalg.eigh(info)
            v = vectors[:, 0] * np.sign(vectors[np.argmax(np.abs(vectors[:, 0])), 0])
            rows.append(dict(step=k, minutes=(a.t[k] - a.t[0]) / 60.0, rows=int(present.sum()),
                             min_eig=values[0], **dict(zip(STATE, v)), P_psi=state.P[2, 2]))
        state = filter_step(model, params, state, a.y[k], (a.u[k], a.dt[k]), (a.s[k],),
                            a.q_scale[k])[0]
    return pd.DataFrame(rows).set_index("step")


def plot_eq15_along_run(runs, windows, gammas=(("paper's γ = 1/3", 1 / 3),)):
    """Per-step largest gamma (log scale) of one or more runs, with the sensor windows shaded.

    ``runs`` maps a label to a table of :func:`eq15_along_run`.
    """
    fig, (ax,) = _figure(1, 10.5, 3.4)
    shade_windows(ax, windows)
    colors = (COLORS["ekf"], COLORS["ehf"], COLORS["soehf"], COLORS["ukf"])
    for i, (label, table) in enumerate(runs.items()):
        stop = table.attrs.get("stopped")
        ax.semilogy(table["minutes"], table["gamma_max"], color=colors[i % 4], lw=1,
                    label=f"largest γ of Eq. 15, {label}"
                    + ("" if stop is None else f": stops at {table['minutes'][stop]:.2g} min (×)"))
        if stop is not None:          # a run that stops at once is otherwise a dot on the axis
            ax.plot([table["minutes"][stop]], [table["gamma_max"][stop]], "x",
                    color=colors[i % 4], ms=9, mew=2, clip_on=False, zorder=5)
    for label, g in gammas:
        ax.axhline(g, color="black", lw=0.8, ls=":")
        ax.text(table["minutes"].iloc[-1], g, label + " ", ha="right", va="bottom", fontsize=8)
    ax.set(xlabel="time [min]", ylabel="γ [1/deg² and 1/(deg/h)²]",
           xlim=(table["minutes"].iloc[0], table["minutes"].iloc[-1]),
           title="Eq. 15 along the shipped CBERS-2 record (S̄ = I, deg and deg/h)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    add_footer(fig, f"{FOOTER} · record default · EHF, Eq. 15 policy raise · engine numpy")
    return fig


def gaussian_through(mu, sigma, n=20000, seed=0, function=np.sin, second=None):
    """A Gaussian ``N(mu, sigma^2)`` through ``function`` (default ``sin``).

    Returns
    -------
    dict
        ``samples`` of the output, their ``mean``, the first-order prediction ``f(mu)`` and
        the second-order one ``f(mu) + f''(mu) sigma^2 / 2`` (``second`` is ``f''``; default
        ``-sin`` for ``sin``).
    """
    rng = np.random.default_rng(seed)
    y = function(rng.normal(mu, sigma, n))
    f2 = (lambda x: -np.sin(x)) if second is None else second
    return dict(samples=y, mean=float(np.mean(y)), first=float(function(mu)),
                second=float(function(mu) + 0.5 * f2(mu) * sigma ** 2))


def plot_gaussian_through(mu=1.0, sigma=0.5, n=20000, seed=0):
    """Histogram of ``sin(x)`` for a Gaussian x, with the three predictions of its mean."""
    g = gaussian_through(mu, sigma, n, seed)
    fig, (ax,) = _figure(1, 6.5, 3.0)
    ax.hist(g["samples"], bins=80, range=(-1, 1), color="0.8", density=True)
    for key, label, color, ls in (("mean", "mean of the samples", "black", "-"),
                                  ("first", "first order: sin μ (EKF, EHF)", COLORS["ehf"], "--"),
                                  ("second", "second order: sin μ (1 − σ²/2) (SOEHF)",
                                   COLORS["soehf"], ":")):
        ax.axvline(g[key], color=color, ls=ls, lw=1.6, label=f"{label}: {g[key]:.3f}")
    ax.set(xlabel="y = sin x [1]", ylabel="density [1]", xlim=(-1, 1),
           title=f"x ~ N({mu:g} rad, ({sigma:g} rad)²) through the pendulum's h")
    ax.legend(fontsize=7, loc="upper left")
    add_footer(fig, f"{FOOTER} · {n} samples, seed {seed}")
    return fig


def second_order_sizes(record, options, every=1):
    """The second-order terms of Eq. 11 along a SOEHF run on a CBERS-2 record (reference engine).

    At each step, ``1/2 tr[d2h_i/dx2 Pbar_k]`` for the DSS rows (deg; NaN where that DSS does
    not measure, so the term is not used) and
    ``1/2 tr[d2f_i/dx2 Pbar_k]`` for the states (deg or deg/h), with the ``Pbar_k`` the SOEHF
    actually carries, and the same terms with the EKF-like ``P_k`` in place of ``Pbar_k``
    (what a Gaussian second-order filter would add).

    Returns
    -------
    pandas.DataFrame
        ``minutes``; ``h_pbar_dss1``, ``h_pbar_dss2``, ``h_P_dss1``, ``h_P_dss2`` (deg);
        ``f_pbar_max``, ``f_P_max`` (largest over the states, deg or deg/h per step).
    """
    from ehf.filters.extended import step as filter_step
    from ehf.runs.pipeline import arrays
    a = arrays(record)
    if np.any(a.substeps != 1):
        raise ValueError("second_order_sizes steps records without gaps only")
    params = options.parameters("soehf", dt=a.dt_nominal)
    state = options.initial_state()
    model = options.model()
    rows = []
    for k in range(len(a.t)):
        if k % every == 0:
            hH = model.h_hessians(state.x, a.s[k])[:2]
            fH = model.f_hessians(state.x, a.u[k], a.dt[k])
            seen = np.where(np.isnan(a.y[k, :2]), np.nan, 1.0)       # terms of absent rows unused
            h_pbar = 0.5 * np.einsum("ijk,kj->i", hH, state.Pbar) * seen
            h_P = 0.5 * np.einsum("ijk,kj->i", hH, state.P) * seen
            rows.append(dict(minutes=(a.t[k] - a.t[0]) / 60.0,
                             h_pbar_dss1=h_pbar[0], h_pbar_dss2=h_pbar[1],
                             h_P_dss1=h_P[0], h_P_dss2=h_P[1],
                             f_pbar_max=np.abs(0.5 * np.einsum("ijk,kj->i", fH, state.Pbar)).max(),
                             f_P_max=np.abs(0.5 * np.einsum("ijk,kj->i", fH, state.P)).max()))
        state = filter_step(model, params, state, a.y[k], (a.u[k], a.dt[k]), (a.s[k],),
                            a.q_scale[k])[0]
    return pd.DataFrame(rows)


def plot_second_order_sizes(table, windows, noise=0.05):
    """The DSS second-order terms (log scale) against the DSS noise, sensor windows shaded."""
    fig, (ax,) = _figure(1, 8.5, 3.2)
    shade_windows(ax, windows)
    for col, label, color, ls in (("h_pbar_dss1", "DSS1, with the SOEHF's P̄", COLORS["soehf"], "-"),
                                  ("h_pbar_dss2", "DSS2, with the SOEHF's P̄", COLORS["soehf"], ":"),
                                  ("h_P_dss1", "DSS1, with P in place of P̄", "0.3", "-"),
                                  ("h_P_dss2", "DSS2, with P in place of P̄", "0.3", ":")):
        ax.semilogy(table["minutes"], np.abs(table[col]), color=color, ls=ls, lw=1, label=label)
    ax.axhline(noise, color="black", lw=0.8)
    ax.text(table["minutes"].iloc[0], noise, f" DSS noise {noise:g}°", va="bottom", fontsize=8)
    ax.set_ylim(1e-10, 1.0)
    ax.set(xlabel="time [min]", ylabel="|½ tr[∂²h/∂x² P̄]| [deg]",
           xlim=(table["minutes"].iloc[0], table["minutes"].iloc[-1]),
           title="second-order terms of the DSS residuals along the shipped record")
    ax.legend(fontsize=7, loc="lower left", ncol=3)
    add_footer(fig, f"{FOOTER} · record default · SOEHF at the paper's parameters · engine numpy")
    return fig


# ----------------------------------------------------------------------------- angle + bias

def angle_bias(dt=0.5, angle_sigma=0.05, q_angle=1e-6, q_bias=1e-6, p0=(1.0, 1.0),
               units="deg"):
    """A two-state angle + gyro-bias model: ``angle_k+1 = angle_k - dt bias_k``, ``y = angle``.

    ``units="deg"``: angle in deg, bias in deg/h (the workbook's units, so the bias enters
    through ``dt / 3600``); ``"si"``: rad and rad/s. The same physical weights in both.

    Returns
    -------
    dict
        ``F, H, Q, R, P0`` as arrays.
    """
    if units == "deg":
        F = np.array([[1.0, -dt / 3600.0], [0.0, 1.0]])
        scale = np.array([1.0, 1.0])
    elif units == "si":
        F = np.array([[1.0, -dt], [0.0, 1.0]])
        scale = np.array([np.pi / 180.0, np.pi / 180.0 / 3600.0])
    else:
        raise ValueError(f"units must be 'deg' or 'si', got {units!r}")
    D = np.diag(scale)
    return dict(F=F, H=np.array([[1.0, 0.0]]),
                Q=D @ np.diag([q_angle, q_bias]) @ D,
                R=np.array([[(angle_sigma * scale[0]) ** 2]]),
                P0=D @ np.diag(np.asarray(p0, dtype=float) ** 2) @ D)


def angle_bias_limits(N=120, dt=0.5):
    """Largest gamma that keeps the a-priori condition and Eq. 15 at every step of the
    angle + bias model, for the units and S_bar choices of the primer's table.

    Returns
    -------
    pandas.DataFrame
        One row per (units, S_bar): ``gamma_prior``, ``gamma_eq15``.
    """
    from ehf.studies.guarantee import gamma_limits
    rows = []
    for units in ("deg", "si"):
        m = angle_bias(dt=dt, units=units)
        for name, S in (("I", np.eye(2)), ("angle only", np.diag([1.0, 0.0])),
                        ("bias only", np.diag([0.0, 1.0]))):
            prior, eq15 = gamma_limits(m["F"], m["H"], m["Q"], m["R"], m["P0"], N, S_bar=S)
            rows.append(dict(units="deg, deg/h" if units == "deg" else "rad, rad/s",
                             S_bar=name, gamma_prior=prior, gamma_eq15=eq15))
    return pd.DataFrame(rows).set_index(["units", "S_bar"])


def energy_ratios(gammas, q=1e-3, r=1.0, p0=1.0, N=40, seeds=range(50)):
    """Eq. 6 on the scalar random walk: the worst-case energy ratio of each gamma's filter
    (exact, :func:`ehf.studies.guarantee.adversarial_disturbances`, predicted estimate) against the
    bound ``1/gamma``, and the ratio that Gaussian disturbances reach (``seeds``).

    Returns
    -------
    pandas.DataFrame
        One row per gamma: ``gamma``, ``bound``, ``worst``, ``gaussian_median`` (over the
        records of ``seeds``), ``prior_ok`` (the a-priori condition held at every step, the
        condition of the promise) and ``eq15_ok``.
    """
    from ehf.studies.guarantee import adversarial_disturbances, energy_ratio, linear_system, linear_filter
    from ehf.studies.guarantee import run_filter
    F, H, Q, R, P0 = (np.eye(1), np.eye(1), np.array([[q]]), np.array([[r]]),
                      np.array([[p0]]))
    rows = []
    for g in gammas:
        wc = adversarial_disturbances(F, H, Q, R, P0, g, N, starts=1, iterations=2)
        gauss = []
        for seed in seeds:
            rec = linear_system(F, H, Q, R, np.zeros(1), P0, N, seed=seed)
            run = run_filter(linear_filter(F, H, Q, R, P0, g), rec.truth, rec.ys)
            gauss.append(energy_ratio(run.predicted, np.eye(1), rec.truth[0], P0, rec.w[:N - 1],
                                      Q, rec.v, R))
        rows.append(dict(gamma=float(g), bound=np.inf if g == 0 else 1.0 / g,
                         worst=wc.J_max, gaussian_median=float(np.median(gauss)),
                         prior_ok=bool(wc.prior_ok), eq15_ok=bool(wc.feasible)))
    table = pd.DataFrame(rows)
    table.attrs["records"] = len(seeds)
    return table


def plot_energy_ratios(table):
    """Worst-case and Gaussian energy ratios of Eq. 5 against the bound 1/gamma of Eq. 6."""
    fig, (ax,) = _figure(1, 8.4, 3.2)
    h = table[table["gamma"] > 0]
    k = table[table["gamma"] == 0]
    gg = np.linspace(h["gamma"].min(), h["gamma"].max(), 200)
    ax.plot(gg, 1.0 / gg, color="black", lw=1, label="bound of Eq. 6: 1/γ")
    ax.plot(h["gamma"], h["worst"], "o-", color=COLORS["ehf"],
            label="worst case over all disturbances (EHF at γ)")
    ax.plot(h["gamma"], h["gaussian_median"], "s--", color=COLORS["ehf"], ms=4, lw=0.8,
            label=f"Gaussian disturbances, median of {table.attrs.get('records', '?')} records")
    if len(k):
        kalman = float(k["worst"].iloc[0])
        ax.axhline(kalman, color=COLORS["ekf"], lw=1,
                   label=f"Kalman filter's worst case: {kalman:.2f}")
        # where the bound 1/gamma falls below the Kalman filter's worst case: from there on
        # the promise says something the Kalman filter does not already deliver
        ax.plot([1.0 / kalman], [kalman], "D", color="black", ms=5,
                label=f"1/γ = Kalman's worst case at γ = {1.0 / kalman:.2f}")
    ax.set(xlabel="γ [1/state unit²]", ylabel="energy ratio J₁ of Eq. 5 [state unit²]",
           yscale="log", title="γ is a promise about the worst case")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    add_footer(fig, f"{FOOTER} · scalar random walk, predicted estimate")
    return fig


__all__ = [name for name in dir() if not name.startswith("_") and name not in (
    "annotations", "inspect", "Fraction", "np", "pd", "recursion", "Linear", "EHF", "EKF", "COLORS",
    "LABELS", "add_footer", "FilterError")]


# ----------------------------------------------------------------------------- notebook 4's figures

BIASES = ("eps_x", "eps_y", "eps_z")


def plot_gamma_sweep(sweep, ekf=None, gamma_star=None, states=BIASES):
    """Mean bias RMSE against gamma (log) per H-infinity filter, with the share of steps at
    which Eq. 15 held; ``ekf`` (a :func:`ehf.studies.montecarlo.summary` table) adds the EKF's level.

    ``sweep`` is :func:`ehf.studies.montecarlo.gamma_sweep`'s table.
    """
    from ehf.models.cbers2 import SYMBOLS, UNITS
    fig, axes = _figure(len(states) + 1, 3.3, 3.0)
    for ax, state in zip(axes, states):
        for f, g in sweep[sweep.state == state].groupby("filter", sort=False):
            ax.semilogx(g["gamma"], g["rmse"], "o" + ("--" if f == "ehf" else ":"),
                        color=COLORS[f], label=LABELS[f], ms=4)
        if ekf is not None:
            ax.axhline(ekf.loc["ekf", (state, "mean")], color=COLORS["ekf"], lw=1.2,
                       label="EKF")
        if gamma_star is not None:
            ax.axvline(gamma_star, color="0.5", lw=0.8, ls=":")
        ax.set(xlabel="γ [1/deg², 1/(deg/h)²]", ylabel=f"mean RMSE of {SYMBOLS[state]} "
               f"[{UNITS[state]}]", title=SYMBOLS[state])
    axes[0].legend(fontsize=7)
    share = sweep[(sweep.state == states[0])]
    for f, g in share.groupby("filter", sort=False):
        axes[-1].semilogx(g["gamma"], g["feasible_share"], "o" + ("--" if f == "ehf" else ":"),
                          color=COLORS[f], label=LABELS[f], ms=4)
    if gamma_star is not None:
        axes[-1].axvline(gamma_star, color="0.5", lw=0.8, ls=":", label="largest γ kept")
    axes[-1].set(xlabel="γ [1/deg², 1/(deg/h)²]", ylabel="share of steps [1]", ylim=(0, 1.05),
                 title="Eq. 15 held")
    axes[-1].legend(fontsize=7)
    add_footer(fig, "ehf notebook 4 · ehf.studies.montecarlo.gamma_sweep · default scenario · S̄ = I · "
                    "Eq. 15 policy guard")
    return fig


def plot_paired_ratios(panels):
    """Median paired RMSE ratios with their 95 % bootstrap intervals, one panel per comparison.

    ``panels`` maps a title to a :func:`ehf.studies.montecarlo.paired_ratio` table. Ratios are drawn as
    ``(ratio - 1)`` in percent, so 0 is "no difference".
    """
    from ehf.models.cbers2 import SYMBOLS
    fig, axes = _figure(len(panels), 3.8, 2.8)
    for ax, (title, table) in zip(axes, panels.items()):
        y = np.arange(len(table))
        mid = 100 * (table["median"] - 1)
        err = np.vstack([mid - 100 * (table["low"] - 1), 100 * (table["high"] - 1) - mid])
        ax.errorbar(mid, y, xerr=err, fmt="o", color=COLORS["soehf"], capsize=3)
        ax.axvline(0, color="black", lw=0.8)
        ax.axvspan(-1, 1, color="0.92", zorder=0)
        ax.set_yticks(y, [SYMBOLS[s] for s in table.index])
        ax.set(xlabel="median RMSE ratio − 1 [%]", ylabel="gyro bias", title=title)
        ax.invert_yaxis()
    add_footer(fig, "ehf notebook 4 · ehf.studies.montecarlo.paired_ratio · 95 % bootstrap intervals of "
                    "the median · grey: ±1 %")
    return fig


def ratio_sentences(paired, a, b, unit=1e-6, unit_name="ppm"):
    """The paired ratios of ``a`` to ``b`` as sentences in ``unit`` (default parts per million):
    for differences too small for the four digits of :func:`ehf.studies.montecarlo.verdict`."""
    lines = []
    for state, r in paired.iterrows():
        lo, mid, hi = ((r[c] - 1) / unit for c in ("low", "median", "high"))
        lines.append(f"{state}: median RMSE ratio {a}/{b} − 1 = {mid:+.1f} {unit_name} "
                     f"[95 % interval {lo:+.1f} to {hi:+.1f} {unit_name}], {a} better in "
                     f"{100 * r['share_a_better']:.0f} % of {int(r['n'])} runs")
    return "\n".join(lines)
