"""The paper's parameters and the default tuning of the CBERS-2 filters.

The paper's P0, Q and R are illegible, so the defaults follow the sensor noise of the
shipped records (:data:`ehf.models.cbers2.NOISE`, ``data/README.md``): R from the DSS and IRES
noise, Q from the gyro angle and rate random walks over the sample interval, P0 from the
expected initial errors. Units throughout: deg for angles, deg/h for biases.
"""

from __future__ import annotations

import numpy as np

from ehf.models.cbers2 import NOISE
from ehf.core.recursion import PAPER_ETA, PAPER_LAMBDA0, PAPER_XI

#: The paper's parameters (Section 3): gamma, eta, xi, lambda0 and x0 (deg, deg/h).
PAPER = {"gamma": 1 / 3, "eta": PAPER_ETA, "xi": PAPER_XI, "lambda0": PAPER_LAMBDA0,
         "x0": (0.0, 0.0, 0.0, 5.76, 4.64, 2.68)}
#: Default initial standard deviations: attitude (deg) and bias (deg/h).
P0_SIGMA = (0.5, 0.5)
_RAD = np.pi / 180
#: Diagonals of the named S_bar weightings of Eq. 15.
S_BAR = {"identity": (1.0,) * 6,                # the paper: L = S = I, errors in deg and deg/h
         "attitude": (1.0,) * 3 + (0.0,) * 3,   # weight the attitude errors only
         # S = I on errors measured in rad and rad/s: what gamma means if the paper's
         # state was in SI units.
         "si": (_RAD**2,) * 3 + ((_RAD / 3600) ** 2,) * 3}


def default_tuning(dt, noise=None, p0_sigma=P0_SIGMA):
    """``P0, Q, R`` in deg, deg/h units for sample interval ``dt`` (s).

    ``Q`` per step: ``ARW^2 dt`` for each angle and ``RRW^2 dt`` for each bias, with the
    random walks converted to per-second units; ``R = diag(dss^2, dss^2, ires^2, ires^2)``.

    Parameters
    ----------
    dt : float
        Sample interval, s.
    noise : dict, optional
        Entries of :data:`ehf.models.cbers2.NOISE` to replace.
    p0_sigma : (float, float)
        Initial standard deviations of attitude (deg) and biases (deg/h).
    """
    nz = dict(NOISE, **(noise or {}))
    arw = nz["gyro_arw"] / 60.0                  # deg/sqrt(s)
    rrw = nz["bias_rrw"] / 60.0                  # deg/h/sqrt(s)
    Q = np.diag([arw**2 * dt] * 3 + [rrw**2 * dt] * 3)
    R = np.diag([nz["dss_sigma"] ** 2] * 2 + [nz["ires_sigma"] ** 2] * 2)
    P0 = np.diag([p0_sigma[0] ** 2] * 3 + [p0_sigma[1] ** 2] * 3)
    return P0, Q, R


#: Across a telemetry gap the gyro is held, but the body keeps moving: the 1-sigma rate
#: error of the hold, deg/s (the simulated attitude moves by up to 0.12 deg over periods of
#: 200-3000 s, rates of up to about 0.004 deg/s).
GAP_RATE_SIGMA = 0.003


def gap_rate_weight(sigma=GAP_RATE_SIGMA):
    """``Q_gap`` (6x6): the variance of the held rate's error, in the attitude angles only.

    Across a gap bridged in n sub-steps of dt, P gains ``(n dt sigma)^2`` in each angle: an
    unknown rate error held for the gap's length (:func:`ehf.core.recursion.step_plan`).
    """
    return np.diag([sigma**2] * 3 + [0.0] * 3)


def s_bar_matrix(S_bar):
    """``S_bar`` from a name of :data:`S_BAR`, a 6-vector diagonal or a 6x6 matrix."""
    if isinstance(S_bar, str):
        if S_bar not in S_BAR:
            raise ValueError(f"S_bar must be one of {tuple(S_BAR)}, six diagonal values or a "
                             f"6x6 matrix; got {S_bar!r}")
        return np.diag(np.asarray(S_BAR[S_bar], dtype=float))
    a = np.asarray(S_bar, dtype=float)
    return np.diag(a) if a.ndim == 1 else a
