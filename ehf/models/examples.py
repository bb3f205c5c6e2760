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
