"""Simulated CBERS-2-like records with ground truth.

The orbit is circular and sun-synchronous (778 km, 98.5 deg, descending node at 10:30
local mean time), the sun comes from the low-precision solar ephemeris of the
Astronomical Almanac, and the Earth's shadow is a cylinder. The true attitude is a
slow geo-pointing residual whose gyro rates follow from the *exact* 3-2-1 kinematics,
including the small precession of the orbit plane, so Eq. 16 is only a first-order
model of the data, as it is in orbit. The DSS angles use the exact sun vector in the
body frame; each DSS reports only while the sun is inside its field of view and the
satellite is in sunlight.

Frames: orbital ``x_o`` transverse (along the velocity), ``y_o = -orbit normal``,
``z_o`` nadir; body = ``C(phi, theta, psi) = R1(phi) R2(theta) R3(psi)`` of the orbital
frame (``ehf.models.cbers2.derivation``). The DSS boresights in the body frame are those implied by
Eq. 17 (:data:`ehf.models.cbers2.DSS1_BORESIGHT`, :data:`ehf.models.cbers2.DSS2_BORESIGHT`), and the sensor
noise defaults are :data:`ehf.models.cbers2.NOISE`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ehf.models.cbers2 import (DSS1_BORESIGHT, DSS2_BORESIGHT, NOISE, OMEGA0, R_EARTH, SEMI_MAJOR_AXIS,
                     dss_angles)

DEG = math.pi / 180
#: Start of the default records: a date in CBERS-2's life (launched Oct 2003, in service until 2009).
EPOCH_JD = 2453810.5            # 2006-03-20 00:00 UTC
OMEGA_SUN_SYNC = 2 * math.pi / (365.2422 * 86400.0)   # rad/s, node precession of a sun-synchronous orbit


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a simulated record. Defaults: the shipped default record.

    Noise levels are assumptions for CBERS-2-class sensors (the real specifications
    are not public); ``data/README.md`` lists them with their reasoning.
    """

    seed: int = 2006
    duration: float = 6030.0             # s, one orbit is 6024.6 s
    dt: float = 0.5                      # s, sample interval (2 Hz)
    epoch_jd: float = EPOCH_JD
    inclination: float = 98.5            # deg
    ltdn_hours: float = 10.5             # local mean time of the descending node
    arg_latitude0: float = 0.0           # deg, argument of latitude at t = 0 (ascending node)
    # True attitude: offsets plus three sinusoids per axis (deg, s).
    attitude_offset_sigma: float = 0.1
    attitude_offset: tuple | None = None  # fixed offsets (deg) instead of random ones
    attitude_amplitude: tuple = (0.02, 0.12)
    attitude_period: tuple = (200.0, 3000.0)
    # Gyros.
    bias0: tuple = (5.76, 4.64, 2.68)    # deg/h, the paper's x0; the truth is drawn around it
    bias0_sigma: float = 0.3             # deg/h
    bias_rrw: float = NOISE["bias_rrw"]    # deg/h/sqrt(h), rate random walk
    gyro_arw: float = NOISE["gyro_arw"]    # deg/sqrt(h), angle random walk
    # Attitude sensors.
    dss_sigma: float = NOISE["dss_sigma"]  # deg
    ires_sigma: float = NOISE["ires_sigma"]  # deg
    dss_fov: float = 64.0                # deg, half-angle of the field of view
    # Stress features.
    dss_outages: tuple = ()              # (start, end) s windows with no DSS data
    outliers: int = 0                    # number of outlier samples per attitude sensor
    outlier_size: float = 1.5            # deg
    dss_misalignment: tuple = (0.0, 0.0, 0.0)  # deg, small rotation of both DSS heads
    # Where the filters' assumptions are wrong (nothing below is in their model).
    noise_dof: float | None = None       # Student-t sensor noise of this many degrees of
                                         # freedom (> 2), scaled to the same sigma; None: Gaussian
    bias_ramp: tuple = (0.0, 0.0, 0.0)   # deg/h per hour, a steady drift of the gyro biases
    # A manoeuvre: (start s, length s, (d_phi, d_theta, d_psi) deg), the 3-2-1 angles move
    # by the given amounts along a smooth (1 - cos) profile, which the gyros see; None: none.
    slew: tuple | None = None


DEFAULT = Scenario()
#: Larger initial attitude error, 15x faster bias drift, DSS outages, outliers, a 0.2 deg DSS misalignment.
STRESS = Scenario(seed=2008, attitude_offset=(1.8, -1.5, 2.2), bias_rrw=0.3,
                  dss_outages=((1500.0, 1900.0), (4300.0, 4500.0)), outliers=12,
                  dss_misalignment=(0.15, -0.1, 0.1))
#: Where the EKF's assumptions are wrong, one thing at a time (the filters keep the default
#: tuning of :data:`ehf.models.cbers2.NOISE`): sensor noise 3x the assumed; heavy-tailed sensor
#: noise (Student-t, 3 degrees of freedom, the same sigma); gyro angle random walk 3x the
#: assumed; an unmodelled bias ramp; an unmodelled DSS misalignment; a 30 deg initial yaw error.
MISSPECIFIED = {
    "noise3x": replace(DEFAULT, dss_sigma=3 * NOISE["dss_sigma"],
                       ires_sigma=3 * NOISE["ires_sigma"]),
    "heavy_tails": replace(DEFAULT, noise_dof=3.0),
    "arw3x": replace(DEFAULT, gyro_arw=3 * NOISE["gyro_arw"]),
    "bias_ramp": replace(DEFAULT, bias_ramp=(0.5, -0.5, 0.5)),
    "misaligned": replace(DEFAULT, dss_misalignment=(0.15, -0.1, 0.1)),
    "large_yaw": replace(DEFAULT, attitude_offset=(0.0, 0.0, 30.0)),
}
#: Where the Euler-angle filters' small-angle model of Eq. 17 is strained by the motion itself:
#: a 40 deg yaw slew over 5 minutes (peak rate 0.21 deg/s, which the gyros see) while both DSS
#: are in view, held to the end of the orbit.
SLEW = replace(DEFAULT, slew=(1800.0, 300.0, (0.0, 0.0, 40.0)))

#: The named scenarios (``python -m ehf simulate --scenario``).
SCENARIOS = {"default": DEFAULT, "stress": STRESS, **MISSPECIFIED, "slew": SLEW}


def sun_direction_eci(jd):
    """Unit sun vector in the mean equatorial frame, Astronomical Almanac low-precision formulae.

    Accuracy about 0.01 deg for 1950-2050, far below the DSS noise.
    """
    n = np.asarray(jd) - 2451545.0
    L = np.deg2rad(280.460 + 0.9856474 * n)
    g = np.deg2rad(357.528 + 0.9856003 * n)
    lam = L + np.deg2rad(1.915) * np.sin(g) + np.deg2rad(0.020) * np.sin(2 * g)
    eps = np.deg2rad(23.439 - 4e-7 * n)
    sin_lam = np.sin(lam)
    return np.stack([np.cos(lam), np.cos(eps) * sin_lam, np.sin(eps) * sin_lam], axis=-1)


def _node_and_inclination(sc):
    """Right ascension of the ascending node at t = 0 and the inclination, rad."""
    sun0 = sun_direction_eci(sc.epoch_jd)
    ra_sun = math.atan2(sun0[1], sun0[0])
    # Local mean time at the ascending node is ltdn + 12 h; 15 deg of right ascension per hour.
    raan = ra_sun + ((sc.ltdn_hours + 12.0) - 12.0) * 15 * DEG
    return raan, sc.inclination * DEG


def orbit(sc, t):
    """Orbital-frame axes, position and frame rate for a circular sun-synchronous orbit.

    Returns
    -------
    axes : ndarray, (N, 3, 3)
        Rows ``x_o, y_o, z_o`` in ECI (so ``axes @ v_eci`` is ``v`` in the orbital frame).
    r : ndarray, (N, 3)
        Position, km.
    w_oi : ndarray, (N, 3)
        Angular rate of the orbital frame w.r.t. inertial space, in the orbital frame, rad/s
        (:func:`orbit_rate`).
    """
    t = np.asarray(t, dtype=float)
    raan, inc = _node_and_inclination(sc)
    u = sc.arg_latitude0 * DEG + OMEGA0 * t
    Om = raan + OMEGA_SUN_SYNC * t
    cos_u, sin_u, cos_Om, sin_Om = np.cos(u), np.sin(u), np.cos(Om), np.sin(Om)
    # P points to the ascending node, Q is 90 deg along the orbit, n = P x Q the orbit normal.
    P = (cos_Om, sin_Om, 0.0)
    Q = (-math.cos(inc) * sin_Om, math.cos(inc) * cos_Om, math.sin(inc))
    n = (math.sin(inc) * sin_Om, -math.sin(inc) * cos_Om, math.cos(inc))
    axes = np.empty(np.shape(t) + (3, 3))
    for i in range(3):
        r_hat = cos_u * P[i] + sin_u * Q[i]
        axes[..., 0, i] = -sin_u * P[i] + cos_u * Q[i]       # x_o: along the velocity
        axes[..., 1, i] = -n[i]                              # y_o: minus the orbit normal
        axes[..., 2, i] = -r_hat                             # z_o: nadir
    return axes, -SEMI_MAJOR_AXIS * axes[..., 2, :], _frame_rate(inc, cos_u, sin_u)


def orbit_rate(sc, t):
    """Angular rate of the orbital frame w.r.t. inertial space, in the orbital frame, rad/s, (N, 3).

    The frame turns at ``OMEGA0`` about the orbit normal ``n`` and the orbit plane precesses at
    ``OMEGA_SUN_SYNC`` about the celestial pole ``z``: ``w = OMEGA0 n + OMEGA_SUN_SYNC z``. In
    the orbital axes (``x_o`` along the velocity, ``y_o = -n``, ``z_o`` nadir), with ``u`` the
    argument of latitude and ``i`` the inclination, ``z = (sin i cos u, -cos i, -sin i sin u)``.
    """
    _, inc = _node_and_inclination(sc)
    u = sc.arg_latitude0 * DEG + OMEGA0 * np.asarray(t, dtype=float)
    return _frame_rate(inc, np.cos(u), np.sin(u))


def _frame_rate(inc, cos_u, sin_u):
    """:func:`orbit_rate` from the cosine and sine of the argument of latitude."""
    w = np.empty(np.shape(cos_u) + (3,))
    w[..., 0] = OMEGA_SUN_SYNC * math.sin(inc) * cos_u
    w[..., 1] = -OMEGA0 - OMEGA_SUN_SYNC * math.cos(inc)
    w[..., 2] = -OMEGA_SUN_SYNC * math.sin(inc) * sin_u
    return w


def _matvec(M, v):
    """``M_k v_k`` for stacks of 3x3 matrices (N, 3, 3) and vectors (N, 3) -> (N, 3).

    Written out over the three columns: for an inner dimension of 3 this is several times
    faster than ``einsum`` or a batched ``matmul``.
    """
    return M[..., 0] * v[..., None, 0] + M[..., 1] * v[..., None, 1] + M[..., 2] * v[..., None, 2]


def dcm(phi, theta, psi):
    """Exact 3-2-1 matrices ``R1(phi) R2(theta) R3(psi)``, angles in rad -> (N, 3, 3)."""
    cf, sf, ct, st, cp, sp = (np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta),
                              np.cos(psi), np.sin(psi))
    C = np.empty(np.broadcast(cf, ct, cp).shape + (3, 3))
    C[..., 0, 0], C[..., 0, 1], C[..., 0, 2] = ct * cp, ct * sp, -st
    C[..., 1, 0], C[..., 1, 1], C[..., 1, 2] = (sf * st * cp - cf * sp, sf * st * sp + cf * cp,
                                                sf * ct)
    C[..., 2, 0], C[..., 2, 1], C[..., 2, 2] = (cf * st * cp + sf * sp, cf * st * sp - sf * cp,
                                                cf * ct)
    return C


def to_body(angles, v):
    """``C(phi, theta, psi) v`` for each row, angles in rad (N, 3), v (N, 3) -> (N, 3).

    The same as ``dcm(...) @ v`` (:func:`dcm`), as the three turns it is made of: by psi
    about z, then by theta about the new y and by phi about the new x, without forming
    the matrices.
    """
    cf, sf, ct, st, cp, sp = (np.cos(angles[:, 0]), np.sin(angles[:, 0]), np.cos(angles[:, 1]),
                              np.sin(angles[:, 1]), np.cos(angles[:, 2]), np.sin(angles[:, 2]))
    x = cp * v[:, 0] + sp * v[:, 1]                 # R3(psi)
    y = cp * v[:, 1] - sp * v[:, 0]
    x, z = ct * x - st * v[:, 2], st * x + ct * v[:, 2]    # R2(theta)
    out = np.empty(np.shape(v))
    out[:, 0], out[:, 1], out[:, 2] = x, cf * y + sf * z, cf * z - sf * y   # R1(phi)
    return out


def body_rate_from_euler(angles, rates):
    """Exact 3-2-1 kinematics: body rate relative to the orbital frame from Euler rates (rad, rad/s)."""
    phi, theta = angles[:, 0], angles[:, 1]
    pd, td, sd = rates[:, 0], rates[:, 1], rates[:, 2]
    cf, sf, st, ct = np.cos(phi), np.sin(phi), np.sin(theta), np.cos(theta)
    w = np.empty(np.shape(angles))
    w[:, 0] = pd - st * sd
    w[:, 1] = cf * td + sf * ct * sd
    w[:, 2] = -sf * td + cf * ct * sd
    return w


def _small_rotation(angles_deg):
    a = np.deg2rad(np.asarray(angles_deg, dtype=float))
    return dcm(a[None, 0], a[None, 1], a[None, 2])[0]


def _attitude(sc, rng, t, dt):
    """Slow geo-pointing residual (deg) at the samples ``t = k dt``, and its angles and exact
    time derivative (deg, deg/s) at the middle of each interval, ``t + dt / 2``: (N, 3) each."""
    offset = (rng.normal(0.0, sc.attitude_offset_sigma, 3) if sc.attitude_offset is None
              else np.asarray(sc.attitude_offset, dtype=float))
    amp = rng.uniform(*sc.attitude_amplitude, (3, 3))
    period = rng.uniform(*sc.attitude_period, (3, 3))
    phase = rng.uniform(0, 2 * np.pi, (3, 3))
    # Angle i is offset_i + sum_j amp_ij sin(omega_ij t + phase_ij); its rate is the sum of
    # amp_ij omega_ij cos(...) = amp_ij omega_ij sin(... + pi / 2).
    omega = 2 * np.pi / period
    phase_m = phase + 0.5 * dt * omega
    angles = offset + _sinusoids(len(t), dt, amp, omega, phase)
    angles_m = offset + _sinusoids(len(t), dt, amp, omega, phase_m)
    rates_m = _sinusoids(len(t), dt, amp * omega, omega, phase_m + 0.5 * np.pi)
    if sc.slew is not None:
        start, length, change = sc.slew
        if not length > 0:
            raise ValueError(f"a slew needs a length > 0 s, got {length}")
        change = np.asarray(change, dtype=float)
        tau = np.clip((t - start) / length, 0.0, 1.0)
        angles = angles + np.outer(0.5 * (1.0 - np.cos(np.pi * tau)), change)
        tm = t + 0.5 * dt
        tau = np.clip((tm - start) / length, 0.0, 1.0)
        inside = (tm > start) & (tm < start + length)
        angles_m = angles_m + np.outer(0.5 * (1.0 - np.cos(np.pi * tau)), change)
        rates_m = rates_m + np.outer(np.where(inside, 0.5 * np.pi / length * np.sin(np.pi * tau),
                                              0.0), change)
    return angles, angles_m, rates_m


def _sinusoids(n, dt, amp, omega, phase):
    """``sum_j amp_ij sin(omega_ij k dt + phase_ij)`` for ``k = 0 .. n-1`` -> (n, 3).

    Each step number is split as ``k = q M + r`` with ``M`` about ``sqrt(n)``, and
    ``sin(a + b) = sin a cos b + cos a sin b`` turns the sum over j into, for each axis i,
    the product of a table over q, (n / M, 6), and one over r, (6, M): about ``2 sqrt(n)``
    sines and cosines per sinusoid instead of ``n``, which were most of a simulation's time.
    """
    M = max(1, math.isqrt(n))
    coarse = omega * (np.arange(-(-n // M)) * (M * dt))[:, None, None] + phase    # (n/M, 3, 3)
    fine = omega * (np.arange(M) * dt)[:, None, None]                              # (M, 3, 3)
    by_q = np.concatenate([amp * np.sin(coarse), amp * np.cos(coarse)], axis=-1)   # (n/M, 3, 6)
    by_r = np.concatenate([np.cos(fine), np.sin(fine)], axis=-1)                   # (M, 3, 6)
    table = by_q.transpose(1, 0, 2) @ by_r.transpose(1, 2, 0)                      # (3, n/M, M)
    return table.reshape(3, -1)[:, :n].T


def _sum3(a):
    """Sum over a last axis of length 3, written out (``np.sum`` is slow for so short an axis)."""
    return a[..., 0] + a[..., 1] + a[..., 2]


def in_shadow(r, sun):
    """Cylindrical Earth shadow: behind the Earth and within one Earth radius of the sun line."""
    along = _sum3(r * sun)
    off = r - along[:, None] * sun
    perp = np.sqrt(_sum3(off * off))
    return (along < 0) & (perp < R_EARTH)


def _sensor_noise(rng, sc, sigma, size):
    """Gaussian noise of ``sigma``, or Student-t of ``sc.noise_dof`` degrees of freedom scaled
    to the same standard deviation (heavy tails the filters' Gaussian R does not know)."""
    if sc.noise_dof is None:
        return rng.normal(0.0, sigma, size)
    nu = sc.noise_dof
    return sigma * math.sqrt((nu - 2.0) / nu) * rng.standard_t(nu, size)


def simulate(scenario=DEFAULT, **changes):
    """Simulate one record.

    Parameters
    ----------
    scenario : Scenario
        :data:`DEFAULT`, :data:`STRESS` or your own.
    **changes
        Fields of the scenario to replace, e.g. ``seed=3`` or ``duration=600``.

    Returns
    -------
    pandas.DataFrame
        Columns of ``ehf.data.COLUMNS`` (measurements NaN where absent), truth included.
    """
    import pandas as pd

    sc = replace(scenario, **changes)
    if not (sc.dt > 0 and sc.duration >= sc.dt):
        raise ValueError(f"need dt > 0 and duration >= dt, got dt={sc.dt}, duration={sc.duration}")
    attitude_seed, noise_seed = np.random.SeedSequence(sc.seed).spawn(2)
    rng = np.random.default_rng(noise_seed)
    t = np.arange(0.0, sc.duration + 0.5 * sc.dt, sc.dt)
    N = t.size

    # Truth: attitude at the samples, and gyro rates at the middle of each interval,
    # which is the interval's mean rate to second order (a rate-integrating gyro).
    angles, angles_m, rates_m = _attitude(sc, np.random.default_rng(attitude_seed), t, sc.dt)
    axes, r, _ = orbit(sc, t)
    a_m = np.deg2rad(angles_m)
    w_bi = (body_rate_from_euler(a_m, np.deg2rad(rates_m))
            + to_body(a_m, orbit_rate(sc, t + 0.5 * sc.dt)))

    b0 = np.asarray(sc.bias0) + rng.normal(0.0, sc.bias0_sigma, 3)
    walk = rng.normal(0.0, sc.bias_rrw * math.sqrt(sc.dt / 3600.0), (N, 3))
    walk[0] = 0.0
    bias = b0 + np.cumsum(walk, axis=0) + np.outer(t / 3600.0, sc.bias_ramp)   # deg/h
    arw = sc.gyro_arw / 60.0 / math.sqrt(sc.dt)                            # deg/s per sample
    bias_m = (bias + 0.5 * np.vstack([walk[1:], np.zeros((1, 3))])      # mid-interval bias
              + 0.5 * sc.dt / 3600.0 * np.asarray(sc.bias_ramp))
    gyro = np.degrees(w_bi) + bias_m / 3600.0 + rng.normal(0.0, arw, (N, 3))

    # Sun in the orbital and body frames, shadow and fields of view.
    jd = sc.epoch_jd + t / 86400.0
    sun = sun_direction_eci(jd)
    s0 = _matvec(axes, sun)
    s0 /= np.sqrt(_sum3(s0 * s0))[:, None]
    sb = to_body(np.deg2rad(angles), s0)
    sb_dss = sb @ _small_rotation(sc.dss_misalignment).T
    dark = in_shadow(r, sun)
    cos_fov = math.cos(sc.dss_fov * DEG)
    dss1, dss2 = dss_angles(sb_dss)
    dss1 = dss1 + _sensor_noise(rng, sc, sc.dss_sigma, N)
    dss2 = dss2 + _sensor_noise(rng, sc, sc.dss_sigma, N)
    outage = np.zeros(N, dtype=bool)
    for start, end in sc.dss_outages:
        outage |= (t >= start) & (t < end)
    dss1[dark | outage | (sb_dss @ DSS1_BORESIGHT < cos_fov)] = np.nan
    dss2[dark | outage | (sb_dss @ DSS2_BORESIGHT < cos_fov)] = np.nan
    ires = angles[:, :2] + _sensor_noise(rng, sc, sc.ires_sigma, (N, 2))
    meas = np.column_stack([dss1, dss2, ires])
    for j in range(4 if sc.outliers else 0):
        valid = np.flatnonzero(np.isfinite(meas[:, j]))
        if valid.size:
            picks = rng.choice(valid, size=min(sc.outliers, valid.size), replace=False)
            meas[picks, j] += sc.outlier_size * rng.choice([-1.0, 1.0], picks.size) \
                * rng.uniform(1.0, 2.0, picks.size)

    columns = {
        "t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
        "s0x": s0[:, 0], "s0y": s0[:, 1], "s0z": s0[:, 2],
        "dss1": meas[:, 0], "dss2": meas[:, 1], "ires_roll": meas[:, 2], "ires_pitch": meas[:, 3],
        "phi_true": angles[:, 0], "theta_true": angles[:, 1], "psi_true": angles[:, 2],
        "eps_x_true": bias[:, 0], "eps_y_true": bias[:, 1], "eps_z_true": bias[:, 2]}
    # One (columns, N) block handed over without a copy: pandas would otherwise copy the
    # columns into such a block itself, at several times the cost.
    return pd.DataFrame(np.stack(list(columns.values())).T, columns=list(columns), copy=False)
