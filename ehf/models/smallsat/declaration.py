"""The small satellite of :mod:`ehf.models.smallsat`, declared in sympy (:mod:`ehf.models.declare`).

Exact 3-2-1 Euler-angle kinematics driven by the bias-corrected gyro, discretised by one
explicit Euler step over the sample interval; the magnetometer reads the reference field
in the body frame, the sun sensor two angles of the body-frame sun vector. Nothing is
expanded in small angles, so the Hessians are large wherever the attitude is: the
workbook's test of what the second-order terms buy on a model that needs them.

Default tuning from the sensor noise (:data:`ehf.models.smallsat.NOISE`): R from the
magnetometer and sun-sensor sigmas, Q from the gyro's angle and rate random walks, P0 from
an initial attitude known to a few degrees and biases to a few deg/h.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ehf.models import attitude, declare
from ehf.models.smallsat import (FIELD_REF, GYRO, MAGNETOMETER, NOISE, STATE, STATE_UNITS,
                                 SUN_REF, SUN_SENSOR)

DEG = sp.pi / 180
HOUR = 3600

#: Initial 1-sigma of the default P0: attitude (deg) and biases (deg/h).
P0_SIGMA = (5.0, 5.0)
#: Plausible ranges of the record columns: gyro rates (deg/s), field (uT), sun vector.
GYRO_RANGE = (-10.0, 10.0)
FIELD_RANGE = (-100.0, 100.0)

phi, theta, psi, b_x, b_y, b_z = X = sp.symbols(" ".join(STATE), real=True)
g = sp.Matrix(sp.symbols(" ".join(GYRO), real=True))
mref = sp.Matrix(sp.symbols(" ".join(FIELD_REF), real=True))
sref = sp.Matrix(sp.symbols(" ".join(SUN_REF), real=True))
LABELS = (r"$\phi$", r"$\theta$", r"$\psi$", r"$b_x$", r"$b_y$", r"$b_z$")


def attitude_matrix():
    """``C = R1(phi) R2(theta) R3(psi)``, inertial -> body, angles in deg."""
    return attitude.matrix_321(DEG * phi, DEG * theta, DEG * psi)


def euler_rates():
    """``B(phi, theta) (g - b)``: the exact 3-2-1 Euler rates (deg/s) of the body rate
    ``g - b`` (deg/s; b in deg/h)."""
    ph, th = DEG * phi, DEG * theta
    B = sp.Matrix([[1, sp.sin(ph) * sp.tan(th), sp.cos(ph) * sp.tan(th)],
                   [0, sp.cos(ph), -sp.sin(ph)],
                   [0, sp.sin(ph) / sp.cos(th), sp.cos(ph) / sp.cos(th)]])
    return B * (g - sp.Matrix([b_x, b_y, b_z]) / HOUR)


def measurements(C=None):
    """``mag = C mref`` (uT) and the sun sensor's ``atan2(s_x, s_z)``, ``atan2(s_y, s_z)``
    (deg) of ``s = C sref``, for the attitude matrix ``C`` (default: the state's 3-2-1
    matrix, :func:`attitude_matrix`; the MEKF's: :data:`ehf.models.attitude.C`)."""
    C = attitude_matrix() if C is None else C
    m, s = C * mref, C * sref
    sig = NOISE
    out = [declare.Measurement(name, m[i], "uT", sigma=sig["mag_sigma"], range=FIELD_RANGE)
           for i, name in enumerate(MAGNETOMETER)]
    out += [declare.Measurement(SUN_SENSOR[0], sp.atan2(s[0], s[2]) / DEG, "deg",
                                sigma=sig["sun_sigma"], range=(-180.0, 180.0)),
            declare.Measurement(SUN_SENSOR[1], sp.atan2(s[1], s[2]) / DEG, "deg",
                                sigma=sig["sun_sigma"], range=(-180.0, 180.0))]
    return out


def _triad(b1, b2, r1, r2):
    """The attitude matrix (reference -> body) of two vector pairs, the first exact (TRIAD)."""
    def frame(a, b):
        t1 = a / np.linalg.norm(a)
        t2 = np.cross(a, b)
        t2 /= np.linalg.norm(t2)
        return np.column_stack([t1, t2, np.cross(t1, t2)])
    return frame(b1, b2) @ frame(r1, r2).T


def initial_attitude(record):
    """The initial estimate of a record: the 3-2-1 angles of the TRIAD attitude (sun vector
    first, then the field) at the first row where the sun sensor reads, biases 0. A record
    whose sun sensor never reads starts from zero attitude.

    The filters' P0 (:data:`P0_SIGMA`) expects an attitude known to a few degrees, which a
    spacecraft's own initial attitude determination gives; TRIAD is that determination.
    """
    a = record[SUN_SENSOR[0]].to_numpy(dtype=float)
    rows = np.flatnonzero(np.isfinite(a) & np.isfinite(record[SUN_SENSOR[1]].to_numpy()))
    if rows.size == 0:
        return (0.0,) * 6
    k = int(rows[0])
    ta, tb = (np.tan(np.radians(float(record[c].iloc[k]))) for c in SUN_SENSOR)
    s_body = np.array([ta, tb, 1.0])
    m_body = np.array([float(record[c].iloc[k]) for c in MAGNETOMETER])
    s_ref = np.array([float(record[c].iloc[k]) for c in SUN_REF])
    m_ref = np.array([float(record[c].iloc[k]) for c in FIELD_REF])
    C = _triad(s_body, m_body, s_ref, m_ref)
    angles = np.degrees([np.arctan2(C[1, 2], C[2, 2]), -np.arcsin(C[0, 2]),
                         np.arctan2(C[0, 1], C[0, 0])])
    return (*angles.tolist(), 0.0, 0.0, 0.0)


def model():
    """The declared small-satellite model (:class:`ehf.models.declare.Model`)."""
    arw = NOISE["gyro_arw"] / 60.0              # deg/sqrt(s)
    rrw = NOISE["bias_rrw"] / 60.0              # deg/h/sqrt(s)
    states = [declare.State(s, u, sigma0=P0_SIGMA[i // 3], walk=(arw, rrw)[i // 3],
                            label=LABELS[i])
              for i, (s, u) in enumerate(zip(X, STATE_UNITS))]
    return declare.model(
        "smallsat", states=states, measurements=measurements(),
        rate=list(euler_rates()) + [0, 0, 0],
        inputs=[declare.Input(v, "deg/s", range=GYRO_RANGE) for v in g],
        signals=[declare.Signal(v, "uT", range=FIELD_RANGE) for v in mref]
        + [declare.Signal(v, "1", range=(-1.0, 1.0)) for v in sref],
        initial=initial_attitude,
        # the same measurements written with the attitude matrix, for the MEKF; the
        # reference frame is inertial
        attitude=attitude.Attitude(angles=X[:3], biases=X[3:], rates=tuple(g),
                                   measurements=tuple(m.expr for m in measurements(attitude.C))),
        doc="Gyros, a three-axis magnetometer and a two-axis sun sensor; exact 3-2-1 "
            "kinematics and Farrenkopf's gyro model (Markley & Crassidis 2014).")


def simulate(seed=None, duration=None, dt=None):
    """A simulated record of the model (:func:`ehf.models.smallsat.simulate.simulate`), the
    shipped default's settings unless changed: what ``python -m ehf simulate --model
    smallsat`` writes."""
    from ehf.models.smallsat import simulate as sim
    changes = {k: v for k, v in (("seed", seed), ("duration", duration), ("dt", dt))
               if v is not None}
    return sim.simulate(sim.DEFAULT, **changes)
