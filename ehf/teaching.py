"""The computations and figures of the H-infinity primer (``notebooks/00_hinf_primer.ipynb``).

Every filter run here goes through the package's own filters (:mod:`ehf.filters`, the
reference engine, on the models of :mod:`ehf.examples` or :mod:`ehf.cbers2`), so what the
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

import numpy as np
import pandas as pd

from . import recursion
from .examples import Linear
from .filters import EHF, EKF
from .plots import COLORS, LABELS, add_footer
from .recursion import FilterError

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
    """One step of the game of Eq. 9 for a scalar state with prior ``xhat0`` and measurement ``y``.

    The cost, multiplied by gamma, is ``gamma s (x - xhat)^2 - (x - xhat0)^2 / p - (y - x)^2 / r``.
    The adversary picks the true ``x`` (that is, the initial error and the measurement noise);
    the estimator picks ``xhat``. The payoff is a parabola in ``x`` with curvature ``-2 a``,
    ``a = 1/p + 1/r - gamma s`` (the Eq. 15 quantity). Where ``a > 0`` the adversary's best
    reply exists and the estimator's worst-case cost is a parabola in ``xhat`` with its minimum
    at the information-weighted estimate ``(xhat0/p + y/r) / (1/p + 1/r)``; where ``a <= 0``
    the adversary's payoff is unbounded for every ``xhat``: no minimiser exists.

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
        ``a`` (Eq. 15 value), ``gamma_max`` (``(1/p + 1/r) / s``), ``xhat`` (the minimiser, NaN
        when none exists), ``curvature`` (second derivative of the worst-case cost in xhat,
        ``inf`` when none exists), ``payoff(x, xhat)`` and ``worst(xhat)`` (callables).
    """
    if not (p > 0 and r > 0 and gamma >= 0 and s >= 0):
        raise ValueError("p and r must be > 0, gamma and s >= 0")
    info = 1.0 / p + 1.0 / r
    a = info - gamma * s
    m = xhat0 / p + y / r

    def payoff(x, xhat):
        x = np.asarray(x, dtype=float)
        return gamma * s * (x - xhat) ** 2 - (x - xhat0) ** 2 / p - (y - x) ** 2 / r

    def worst(xhat):
        xhat = np.asarray(xhat, dtype=float)
        if a <= 0:
            return np.full(xhat.shape, np.inf)
        b = m - gamma * s * xhat
        c = gamma * s * xhat ** 2 - xhat0 ** 2 / p - y ** 2 / r
        return c + b ** 2 / a

    exists = a > 0
    return dict(a=a, gamma_max=np.inf if s == 0 else info / s,
                xhat=m / info if exists else np.nan,
                curvature=2 * gamma * s * info / a if exists else np.inf,
                payoff=payoff, worst=worst)


def plot_scalar_game(gamma, p=1.0, r=1.0, s=1.0, xhat0=0.0, y=1.0):
    """The adversary's payoff against the true state, and the estimator's worst-case cost."""
    g = scalar_game(p, r, gamma, s, xhat0, y)
    fig, (left, right) = _figure(2, 4.6, 3.0)
    x = np.linspace(-4, 5, 401)
    xhat = g["xhat"] if np.isfinite(g["xhat"]) else (xhat0 / p + y / r) / (1 / p + 1 / r)
    left.plot(x, g["payoff"](x, xhat), color=COLORS["ehf"])
    left.axvline(xhat, color="0.5", ls=":", lw=1)
    left.set(xlabel="true state x chosen by the adversary [state unit]",
             ylabel="γ × cost of Eq. 9 [1]", ylim=(-25, 10),
             title=f"adversary's payoff at x̂ = {xhat:.2f}")
    right.set(xlabel="estimate x̂ [state unit]", ylabel="worst case over x [1]",
              title=f"Eq. 15: 1/p + 1/r − γs = {g['a']:.2f}")
    xh = np.linspace(-1.5, 2.5, 201)
    if g["a"] > 0:
        right.plot(xh, g["worst"](xh), color=COLORS["ehf"])
        right.plot([g["xhat"]], [g["worst"](g["xhat"])], "o", color="black",
                   label=f"minimiser x̂ = {g['xhat']:.2f}")
        right.set_ylim(-2, 12)
        right.legend(loc="upper right", fontsize=8)
    else:
        right.set_ylim(-2, 12)
        right.text(0.5, 0.5, "no minimiser:\nthe adversary's payoff\nis unbounded for every x̂",
                   ha="center", va="center", transform=right.transAxes, color=COLORS["ehf"])
    add_footer(fig, f"{FOOTER} · p = {p:g}, r = {r:g}, s = {s:g}, γ = {gamma:.3g}, "
                    f"γ_max = {g['gamma_max']:.3g}")
    return fig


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
        ``predicted_failure`` and ``observed_failure`` (step index, or None).
    """
    measured = np.ones(N, dtype=bool)
    measured[outage[0]:outage[1]] = False
    gain = np.where(measured, 1.0 / r, 0.0) - gamma * s
    predicted = 1.0 / p0 + np.concatenate([[0.0], np.cumsum(gain)])
    bad = np.flatnonzero(predicted[1:] <= 0)
    predicted_failure = int(bad[0]) if bad.size else None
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
                predicted_failure=predicted_failure, observed_failure=observed_failure)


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
    cmap = __import__("matplotlib").colormaps["viridis"]
    for i, g in enumerate(gammas):
        x = _walk_filter(g, q, r, s).run((truth + noise)[:, None]).x[:, 0]
        left.plot(x, color=cmap(i / max(1, len(gammas) - 1)), lw=0.9,
                  label=f"γ = {g:g}" + (" (Kalman)" if g == 0 else ""))
    left.set(xlabel="step k", ylabel="estimate [state unit]", ylim=(-0.6, 1.6),
             title="one noisy record with an unmodelled jump")
    left.legend(fontsize=7, loc="upper left")
    for i, row in table.iterrows():
        right.plot(row["recovery_steps"], row["noise_std"], "o",
                   color=cmap(i / max(1, len(gammas) - 1)))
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
    """The lines of :func:`ehf.recursion.step` from the information matrix to Eq. 12: the
    part that makes the step an EKF, an EHF or a SOEHF step, with its equation numbers."""
    lines = inspect.getsource(recursion.step).splitlines()
    start = next(i for i, line in enumerate(lines) if "P_inv = spd_inverse_from_factor" in line)
    stop = next(i for i, line in enumerate(lines) if "P_next = predicted_matrix" in line)
    return "\n".join(line[4:] for line in lines[start:stop + 1])


# ----------------------------------------------------------------------------- CBERS-2

def sensor_windows(record, columns=("dss1", "dss2")):
    """The intervals (in minutes from the record's start) in which each sensor reads.

    Returns
    -------
    list of (name, start_min, end_min)
    """
    t = record["t"].to_numpy(dtype=float)
    minutes = (t - t[0]) / 60.0
    out = []
    for c in columns:
        present = record[c].notna().to_numpy()
        edges = np.diff(np.concatenate([[0], present.astype(int), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            out.append((c, float(minutes[a]), float(minutes[b - 1])))
    return out


def shade_windows(ax, windows, colors=("#fdd49e", "#c6dbef")):
    """Shade the sensor windows of :func:`sensor_windows` on ``ax`` (x in minutes)."""
    names = list(dict.fromkeys(w[0] for w in windows))
    for name, a, b in windows:
        i = names.index(name)
        ax.axvspan(a, b, ymin=i / len(names), ymax=(i + 1) / len(names),
                   color=colors[i % len(colors)], zorder=0)
    for i, name in enumerate(names):
        ax.text(1.0, (i + 0.5) / len(names), f" {name.upper()} sees the sun",
                transform=ax.transAxes, fontsize=7, va="center", ha="left",
                color="0.3", rotation=90)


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
    from .filters import step as filter_step
    from .pipeline import arrays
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


def plot_eq15_along_run(runs, windows, gammas=(("paper's γ = 1/3", 1 / 3),)):
    """Per-step largest gamma (log scale) of one or more runs, with the sensor windows shaded.

    ``runs`` maps a label to a table of :func:`eq15_along_run`.
    """
    fig, (ax,) = _figure(1, 8.5, 3.4)
    shade_windows(ax, windows)
    colors = (COLORS["ekf"], COLORS["ehf"], COLORS["soehf"], COLORS["ukf"])
    for i, (label, table) in enumerate(runs.items()):
        ax.semilogy(table["minutes"], table["gamma_max"], color=colors[i % 4], lw=1,
                    label=f"largest γ of Eq. 15, {label}")
    for label, g in gammas:
        ax.axhline(g, color="black", lw=0.8, ls=":")
        ax.text(table["minutes"].iloc[0], g, " " + label, ha="left", va="bottom", fontsize=8)
    ax.set(xlabel="time [min]", ylabel="γ [1/deg² and 1/(deg/h)²]",
           xlim=(table["minutes"].iloc[0], table["minutes"].iloc[-1]),
           title="Eq. 15 along the shipped CBERS-2 record (S̄ = I, deg and deg/h)")
    ax.legend(fontsize=7, loc="lower right")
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
    from .filters import step as filter_step
    from .pipeline import arrays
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
    ax.legend(fontsize=7, loc="lower left", ncol=2)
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
    from .guarantee import gamma_limits
    rows = []
    for units in ("deg", "si"):
        m = angle_bias(dt=dt, units=units)
        for name, S in (("I", np.eye(2)), ("angle only", np.diag([1.0, 0.0])),
                        ("bias only", np.diag([0.0, 1.0]))):
            prior, eq15 = gamma_limits(m["F"], m["H"], m["Q"], m["R"], m["P0"], N, S_bar=S)
            rows.append(dict(units="deg, deg/h" if units == "deg" else "rad, rad/s",
                             S_bar=name, gamma_prior=prior, gamma_eq15=eq15))
    return pd.DataFrame(rows).set_index(["units", "S_bar"])


def energy_ratios(gammas, q=1e-3, r=1.0, p0=1.0, N=40, seeds=range(5)):
    """Eq. 6 on the scalar random walk: the worst-case energy ratio of each gamma's filter
    (exact, :func:`ehf.guarantee.adversarial_disturbances`, predicted estimate) against the
    bound ``1/gamma``, and the ratio that Gaussian disturbances reach (``seeds``).

    Returns
    -------
    pandas.DataFrame
        One row per gamma: ``gamma``, ``bound``, ``worst``, ``gaussian_median``.
    """
    from .guarantee import adversarial_disturbances, energy_ratio, linear_system, linear_filter
    from .guarantee import run_filter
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
                         worst=wc.J_max, gaussian_median=float(np.median(gauss))))
    return pd.DataFrame(rows)


def plot_energy_ratios(table):
    """Worst-case and Gaussian energy ratios of Eq. 5 against the bound 1/gamma of Eq. 6."""
    fig, (ax,) = _figure(1, 6.0, 3.2)
    h = table[table["gamma"] > 0]
    k = table[table["gamma"] == 0]
    gg = np.linspace(h["gamma"].min(), h["gamma"].max(), 200)
    ax.plot(gg, 1.0 / gg, color="black", lw=1, label="bound of Eq. 6: 1/γ")
    ax.plot(h["gamma"], h["worst"], "o-", color=COLORS["ehf"],
            label="worst case over all disturbances (EHF at γ)")
    ax.plot(h["gamma"], h["gaussian_median"], "s--", color=COLORS["ehf"], ms=4, lw=0.8,
            label="Gaussian disturbances, median of 5")
    if len(k):
        ax.axhline(float(k["worst"].iloc[0]), color=COLORS["ekf"], lw=1,
                   label=f"Kalman filter's worst case: {float(k['worst'].iloc[0]):.2f}")
    ax.set(xlabel="γ [1/state unit²]", ylabel="energy ratio J₁ of Eq. 5 [state unit²]",
           yscale="log", title="γ is a promise about the worst case")
    ax.legend(fontsize=7, loc="upper right")
    add_footer(fig, f"{FOOTER} · scalar random walk, predicted estimate")
    return fig


__all__ = [name for name in dir() if not name.startswith("_") and name not in (
    "annotations", "inspect", "np", "pd", "recursion", "Linear", "EHF", "EKF", "COLORS",
    "LABELS", "add_footer", "FilterError")]


# ----------------------------------------------------------------------------- notebook 4's figures

BIASES = ("eps_x", "eps_y", "eps_z")


def plot_gamma_sweep(sweep, ekf=None, gamma_star=None, states=BIASES):
    """Mean bias RMSE against gamma (log) per H-infinity filter, with the share of steps at
    which Eq. 15 held; ``ekf`` (a :func:`ehf.montecarlo.summary` table) adds the EKF's level.

    ``sweep`` is :func:`ehf.montecarlo.gamma_sweep`'s table.
    """
    from .cbers2 import SYMBOLS, UNITS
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
    add_footer(fig, "ehf notebook 4 · ehf.montecarlo.gamma_sweep · default scenario · S̄ = I · "
                    "Eq. 15 policy guard")
    return fig


def plot_paired_ratios(panels):
    """Median paired RMSE ratios with their 95 % bootstrap intervals, one panel per comparison.

    ``panels`` maps a title to a :func:`ehf.montecarlo.paired_ratio` table. Ratios are drawn as
    ``(ratio - 1)`` in percent, so 0 is "no difference".
    """
    from .cbers2 import SYMBOLS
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
    add_footer(fig, "ehf notebook 4 · ehf.montecarlo.paired_ratio · 95 % bootstrap intervals of "
                    "the median · grey: ±1 %")
    return fig


def ratio_sentences(paired, a, b, unit=1e-6, unit_name="ppm"):
    """The paired ratios of ``a`` to ``b`` as sentences in ``unit`` (default parts per million):
    for differences too small for the four digits of :func:`ehf.montecarlo.verdict`."""
    lines = []
    for state, r in paired.iterrows():
        lo, mid, hi = ((r[c] - 1) / unit for c in ("low", "median", "high"))
        lines.append(f"{state}: median RMSE ratio {a}/{b} − 1 = {mid:+.1f} {unit_name} "
                     f"[95 % interval {lo:+.1f} to {hi:+.1f} {unit_name}], {a} better in "
                     f"{100 * r['share_a_better']:.0f} % of {int(r['n'])} runs")
    return "\n".join(lines)
