"""Textbook models that run through the same filters as CBERS-2.

Each offers ``f, F, f_hessians, h, H, h_hessians`` on 1-D states, like
:class:`ehf.models.cbers2.Cbers2Model`, so the filters in :mod:`ehf.filters` take them as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class Linear:
    """Linear model ``x_{k+1} = F x_k``, ``y_k = H x_k`` (no inputs); its Hessians are zero."""

    #: The H-infinity promise of Eq. 6 is a theorem about such models
    #: (:func:`ehf.runs.scoring.bound_applies`).
    linear: ClassVar[bool] = True
    F_matrix: np.ndarray
    H_matrix: np.ndarray

    def f(self, x):
        return self.F_matrix @ x

    def F(self, x):
        return np.array(self.F_matrix, dtype=float)

    def f_hessians(self, x):
        n = self.F_matrix.shape[0]
        return np.zeros((n, n, n))

    def h(self, x):
        return self.H_matrix @ x

    def H(self, x):
        return np.array(self.H_matrix, dtype=float)

    def h_hessians(self, x):
        m, n = self.H_matrix.shape
        return np.zeros((m, n, n))


@dataclass(frozen=True)
class Pendulum:
    """Undamped pendulum, one Euler step of ``dt``, observed through ``sin(angle)``.

    State ``x = [angle (rad), rate (rad/s)]``; ``f(x) = [a + dt w, w - dt (g/L) sin a]``;
    ``h(x) = [sin a]`` (the bob's horizontal position over L). Both are curved in ``a``,
    so the second-order terms of the SOEHF do not vanish.
    """

    dt: float = 0.05
    g_over_L: float = 9.81

    def f(self, x):
        a, w = x
        return np.array([a + self.dt * w, w - self.dt * self.g_over_L * np.sin(a)])

    def F(self, x):
        a, _ = x
        return np.array([[1.0, self.dt], [-self.dt * self.g_over_L * np.cos(a), 1.0]])

    def f_hessians(self, x):
        a, _ = x
        out = np.zeros((2, 2, 2))
        out[1, 0, 0] = self.dt * self.g_over_L * np.sin(a)
        return out

    def h(self, x):
        return np.array([np.sin(x[0])])

    def H(self, x):
        return np.array([[np.cos(x[0]), 0.0]])

    def h_hessians(self, x):
        out = np.zeros((1, 2, 2))
        out[0, 0, 0] = -np.sin(x[0])
        return out

    def simulate(self, x0, steps, r, seed=0):
        """True states and noisy measurements (std ``r``) over ``steps`` steps."""
        rng = np.random.default_rng(seed)
        xs = [np.asarray(x0, dtype=float)]
        for _ in range(steps - 1):
            xs.append(self.f(xs[-1]))
        xs = np.array(xs)
        return xs, np.sin(xs[:, :1]) + rng.normal(0.0, r, (steps, 1))


# ----------------------------------------------------------------------------- declared

#: The declared pendulum's constants: gravity over length (1/s^2), the bob sensor's noise
#: (in units of L) and the sample interval of its simulated records (s).
G_OVER_L, BOB_SIGMA, DT = 9.81, 0.02, 0.05


def model():
    """The pendulum as a declaration (:mod:`ehf.models.declare`): the physics of
    :class:`Pendulum`, discretised by a symplectic Euler step over each record's own
    interval (the angle first, then the rate at the new angle: explicit Euler would add
    energy at every step, about 1 % per step at 20 Hz), run compiled like any declared
    model. ``--model pendulum``."""
    import sympy as sp

    from ehf.models import declare
    a, w, k = sp.symbols("angle rate g_over_L", real=True)
    return declare.model(
        "pendulum",
        states=[declare.State(a, "rad", sigma0=0.3, walk=1e-3, label="angle", x0=0.3),
                declare.State(w, "rad/s", sigma0=0.3, walk=1e-2, label="rate")],
        constants=[declare.Constant(k, G_OVER_L, "1/s^2")],
        step=[a + declare.dt * w, w - declare.dt * k * sp.sin(a + declare.dt * w)],
        measurements=[declare.Measurement("bob_x", sp.sin(a), "L", sigma=BOB_SIGMA,
                                          range=(-1.5, 1.5))],
        doc="An undamped pendulum seen through its bob's horizontal position (teaching).")


def linear(F, H, name="linear", sigma0=1.0, walk=0.1, sigma=1.0):
    """``x_{k+1} = F x_k``, ``y_k = H x_k`` as a declaration (:mod:`ehf.models.declare`): the
    model of :class:`Linear`, run compiled like any declared model, on whose runs the
    promise of Eq. 6 is a theorem (``Model.linear``).

    States ``x1 ... xn`` and measurements ``y1 ... ym`` in unit "1"; ``sigma0``, ``walk`` and
    ``sigma`` give the default P0, Q (per s) and R, each the same for every component.

    Examples
    --------
    >>> import numpy as np
    >>> m = linear(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.0]]))
    >>> m.linear, m.F([0.0, 0.0], [], 0.1).tolist()
    (True, [[1.0, 0.1], [0.0, 1.0]])
    """
    import sympy as sp

    from ehf.models import declare
    F, H = np.atleast_2d(np.asarray(F, dtype=float)), np.atleast_2d(np.asarray(H, dtype=float))
    n, m = F.shape[0], H.shape[0]
    if F.shape != (n, n) or H.shape != (m, n):
        raise ValueError(f"F must be n x n and H m x n, got {F.shape} and {H.shape}")
    X = sp.Matrix(sp.symbols(f"x1:{n + 1}", real=True))
    # sp.nsimplify keeps each entry as the number given (a Float would print its 17 digits)
    Fs, Hs = (sp.Matrix(M.tolist()).applyfunc(sp.nsimplify) for M in (F, H))
    reach = float(np.abs(H).sum(axis=1).max()) * 1e3 + 1.0
    return declare.model(
        name, states=[declare.State(x, "1", sigma0=sigma0, walk=walk) for x in X],
        step=list(Fs * X),
        measurements=[declare.Measurement(f"y{i + 1}", e, "1", sigma=sigma, range=(-reach, reach))
                      for i, e in enumerate(Hs * X)],
        doc="A linear model x_k+1 = F x_k, y_k = H x_k (teaching: the theorem's own case).")


def simulate(seed=None, duration=None, dt=None):
    """A record of the declared pendulum with truth: released from 0.5 rad at rest, its bob
    read with :data:`BOB_SIGMA` noise; 30 s at :data:`DT` unless changed."""
    import pandas as pd
    dt = DT if dt is None else float(dt)
    steps = int(round((30.0 if duration is None else float(duration)) / dt)) + 1
    def field(x):
        return np.array([x[1], -G_OVER_L * np.sin(x[0])])

    fine = 20                          # the truth: RK4 in finer steps than the filter's
    h = dt / fine
    x, xs = np.array([0.5, 0.0]), []
    for _ in range(steps):
        xs.append(x)
        for _ in range(fine):
            k1 = field(x)
            k2 = field(x + h / 2 * k1)
            k3 = field(x + h / 2 * k2)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + field(x + h * k3))
    xs = np.array(xs)
    rng = np.random.default_rng(7 if seed is None else seed)
    return pd.DataFrame({"t": dt * np.arange(steps),
                         "bob_x": np.sin(xs[:, 0]) + rng.normal(0.0, BOB_SIGMA, steps),
                         "angle_true": xs[:, 0], "rate_true": xs[:, 1]})
