"""CBERS-2: its vocabulary (state, units, sensors, geometry, noise) and the numeric model.

Everything that names or sizes something of the satellite lives here, once: the model,
the simulator, the loader, the tuning and the figures read it from this module.
CBERS-2 is declared as any model is (:func:`ehf.models.cbers2.derivation.declaration`,
:mod:`ehf.models.declare`), once per variant of Eqs. 16-17; the package ships each
variant's generated module (``ehf/models/cbers2/_generated_<kinematics>_<dss>.py``), which
``python -m ehf.models.cbers2.derivation`` writes, so importing this module needs numpy only.

Units: state ``x = [phi, theta, psi, eps_x, eps_y, eps_z]`` in deg and deg/h; gyro
outputs ``u = [g_x, g_y, g_z]`` in deg/s; ``dt`` in s; ``s`` the unit sun vector in the
orbital frame; measurements ``y = [dss1, dss2, ires_roll, ires_pitch]`` in deg.

Examples
--------
>>> from ehf.models import cbers2
>>> m = cbers2.model()
>>> m.F([0, 0, 0, 5.76, 4.64, 2.68], [0, -0.0598, 0], 0.5).shape
(6, 6)
"""

from __future__ import annotations

import functools
import importlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

MU_EARTH = 398600.4418          # km^3/s^2
R_EARTH = 6378.137              # km, equatorial
ALTITUDE = 778.0                # km, CBERS-2 circular orbit
SEMI_MAJOR_AXIS = R_EARTH + ALTITUDE
#: Orbital rate of the circular 778 km orbit, rad/s (about 1.0429e-3; period 100.4 min).
OMEGA0 = math.sqrt(MU_EARTH / SEMI_MAJOR_AXIS**3)

#: The state, its units and its symbols: attitude (3-2-1 Euler angles of the body w.r.t. the
#: orbital frame) in deg, gyro biases in deg/h.
STATE = ("phi", "theta", "psi", "eps_x", "eps_y", "eps_z")
STATE_UNITS = ("deg", "deg", "deg", "deg/h", "deg/h", "deg/h")
UNITS = dict(zip(STATE, STATE_UNITS))
SYMBOLS = dict(zip(STATE, (r"$\phi$", r"$\theta$", r"$\psi$", r"$\varepsilon_x$",
                           r"$\varepsilon_y$", r"$\varepsilon_z$")))
#: The measurements of Eq. 17, all in deg: two DSS angles, IRES roll and pitch.
MEASUREMENTS = ("dss1", "dss2", "ires_roll", "ires_pitch")
#: The gyro outputs (deg/s) and the sun vector in the orbital frame (unit).
GYRO = ("gx", "gy", "gz")
SUN = ("s0x", "s0y", "s0z")
N_X, N_Y = 6, 4

#: Model variants: Eq. 16 derived from the 3-2-1 kinematics or as printed; Eq. 17 with the
#: first-order sun vector or as printed (``docs/model.md``).
KINEMATICS = ("derived", "printed")
DSS_FORMS = ("corrected", "printed")

# The sensor geometry of Eq. 17. DSS1 reads arctan(-s_y / (s_x cos 60 + s_z cos 150)), so its
# boresight makes 60 deg with x_b and 150 deg with z_b; DSS2 reads 24 + arctan(s_x / s_z),
# a head canted 24 deg about y_b. Angles in whole degrees, so sympy keeps them exact.
DSS1_AXIS_ANGLES = (60, 150)
DSS2_CANT = 24
DSS1_BORESIGHT = np.array([math.cos(math.radians(DSS1_AXIS_ANGLES[0])), 0.0,
                           math.cos(math.radians(DSS1_AXIS_ANGLES[1]))])
DSS2_BORESIGHT = np.array([math.sin(math.radians(DSS2_CANT)), 0.0,
                           -math.cos(math.radians(DSS2_CANT))])

#: Sensor noise of CBERS-2-class sensors, assumed (the specifications are not public;
#: ``data/README.md``): DSS and IRES noise in deg, gyro angle random walk in deg/sqrt(h),
#: bias rate random walk in deg/h/sqrt(h). The simulator's defaults and the default tuning.
NOISE = {"dss_sigma": 0.05, "ires_sigma": 0.08, "gyro_arw": 0.05, "bias_rrw": 0.02}


def dss_angles(sb):
    """Exact DSS1 and DSS2 readings (deg) for body-frame sun vectors ``sb`` (N, 3), Eq. 17."""
    sb = np.asarray(sb, dtype=float)
    y1 = np.degrees(np.arctan(-sb[:, 1] / (sb @ DSS1_BORESIGHT)))
    y2 = DSS2_CANT + np.degrees(np.arctan(sb[:, 0] / sb[:, 2]))
    return y1, y2


@functools.cache
def _generated(kinematics, dss):
    """A variant's generated module (imported on first use: a run loads only its own)."""
    return importlib.import_module(f"{__name__}._generated_{kinematics}_{dss}")


def _vector(v, n, name):
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


@dataclass(frozen=True)
class Cbers2Model:
    """Eqs. 16-17 for one choice of kinematics and DSS form.

    Use :func:`model` to build one. Every method takes 1-D arrays and returns a new
    array; the Hessians are stacked along the first axis (``[i]`` is ``d2(.)_i/dx2``).

    Attributes
    ----------
    kinematics : {"derived", "printed"}
        Eq. 16 as derived from the 3-2-1 kinematics (default) or as printed.
    dss : {"corrected", "printed"}
        Eq. 17 with the first-order sun vector (default) or as printed.
    omega0 : float
        Orbital rate, rad/s.
    linear : bool
        False: no H-infinity theorem covers a run on it (:func:`ehf.runs.scoring.bound_applies`).
    """

    linear: ClassVar[bool] = False
    #: The vocabulary every model offers (:mod:`ehf.models.declare` has the same names):
    #: the record's columns, the units and the figures' labels.
    name: ClassVar[str] = "cbers2"
    state: ClassVar[tuple] = STATE
    state_units: ClassVar[tuple] = STATE_UNITS
    labels: ClassVar[tuple] = tuple(SYMBOLS[s] for s in STATE)
    inputs: ClassVar[tuple] = GYRO
    signals: ClassVar[tuple] = SUN
    measurements: ClassVar[tuple] = MEASUREMENTS
    measurement_units: ClassVar[tuple] = ("deg",) * len(MEASUREMENTS)
    kinematics: str = KINEMATICS[0]
    dss: str = DSS_FORMS[0]
    omega0: float = OMEGA0
    n: int = N_X
    m: int = N_Y

    def __post_init__(self):
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, got {self.kinematics!r}")
        if self.dss not in DSS_FORMS:
            raise ValueError(f"dss must be one of {DSS_FORMS}, got {self.dss!r}")
        if not (math.isfinite(self.omega0) and self.omega0 > 0):
            raise ValueError(f"omega0 must be a positive rate in rad/s, got {self.omega0!r}")

    @property
    def generated(self):
        """The variant's generated module, as a declared model's (:mod:`ehf.models.declare`):
        ``f, F, f_hessians (x, u, dt, p, out)`` and ``h, H, h_hessians (x, s, p, out)``."""
        return _generated(self.kinematics, self.dss)

    @property
    def attitude(self):
        """True: CBERS-2 declares its attitude (:func:`ehf.models.cbers2.derivation.mekf_attitude`),
        so the MEKF runs it."""
        return bool(self.generated.ATTITUDE)

    @property
    def source(self):
        """The generated module's file."""
        return Path(self.generated.__file__)

    @property
    def p(self):
        """The constants of the generated functions: ``[omega0]``."""
        return np.array([self.omega0])

    @property
    def x0(self):
        """The default initial estimate: the paper's (:data:`ehf.models.cbers2.tuning.PAPER`)."""
        from ehf.models.cbers2.tuning import PAPER
        return PAPER["x0"]

    def default_tuning(self, dt):
        """``P0, Q, R`` for sample interval ``dt`` (:func:`ehf.models.cbers2.tuning.default_tuning`)."""
        from ehf.models.cbers2.tuning import default_tuning
        return default_tuning(dt)

    def gap_rate_weight(self):
        """``Q_gap`` across a bridged gap (:func:`ehf.models.cbers2.tuning.gap_rate_weight`)."""
        from ehf.models.cbers2.tuning import gap_rate_weight
        return gap_rate_weight()

    @property
    def s_bar_names(self):
        """The named ``S_bar`` weightings (:data:`ehf.models.cbers2.tuning.S_BAR`)."""
        from ehf.models.cbers2.tuning import S_BAR
        return tuple(S_BAR)

    def s_bar(self, S_bar):
        """Eq. 15's ``S_bar`` from a name, a diagonal or a matrix (:func:`ehf.models.cbers2.tuning.s_bar_matrix`)."""
        from ehf.models.cbers2.tuning import s_bar_matrix
        return s_bar_matrix(S_bar)

    def _fill(self, name, args, shape):
        """The generated function ``name`` at ``args`` (and the constants) into new zeros."""
        out = np.zeros(shape)
        getattr(self.generated, name)(*args, self.p, out)
        return out

    def f(self, x, u, dt):
        """Discrete map of Eq. 16, ``x_{k+1} = f(x_k, u_k)`` over ``dt`` seconds -> (6,)."""
        return self._fill("f", (_vector(x, 6, "x"), _vector(u, 3, "u"), float(dt)), (6,))

    def F(self, x, u, dt):
        """Jacobian ``df/dx`` -> (6, 6)."""
        return self._fill("F", (_vector(x, 6, "x"), _vector(u, 3, "u"), float(dt)), (6, 6))

    def f_hessians(self, x, u, dt):
        """Hessians ``d2f_i/dx2`` -> (6, 6, 6)."""
        return self._fill("f_hessians", (_vector(x, 6, "x"), _vector(u, 3, "u"), float(dt)),
                          (6, 6, 6))

    def h(self, x, s):
        """Measurements of Eq. 17 (deg) for the sun vector ``s`` -> (4,)."""
        return self._fill("h", (_vector(x, 6, "x"), _vector(s, 3, "s")), (4,))

    def H(self, x, s):
        """Jacobian ``dh/dx`` -> (4, 6)."""
        return self._fill("H", (_vector(x, 6, "x"), _vector(s, 3, "s")), (4, 6))

    def h_hessians(self, x, s):
        """Hessians ``d2h_i/dx2`` -> (4, 6, 6)."""
        return self._fill("h_hessians", (_vector(x, 6, "x"), _vector(s, 3, "s")), (4, 6, 6))


def model(dss=DSS_FORMS[0], kinematics=KINEMATICS[0], omega0=OMEGA0):
    """The CBERS-2 model of Eqs. 16-17.

    Parameters
    ----------
    dss : {"corrected", "printed"}
        Third sun-vector component of Eq. 17: ``S0z - phi S0y + theta S0x`` (first-order
        rotation, default) or ``S0z - phi S0y - theta S0z`` as printed in the paper.
    kinematics : {"derived", "printed"}
        Eq. 16 from the first-order 3-2-1 kinematics (default) or as printed; see
        ``ehf.models.cbers2.derivation``.
    omega0 : float
        Orbital rate in rad/s (default: circular orbit at 778 km).

    Returns
    -------
    Cbers2Model
    """
    return Cbers2Model(kinematics=kinematics, dss=dss, omega0=float(omega0))
