"""Symbolic CBERS-2 model: Eqs. 16-17 of Silva, Kuga & Zanardi, derived with sympy.

This module is the single source of the model. It builds

* the continuous kinematics of Eq. 16, either as printed in the paper or as derived
  here from the 3-2-1 direction cosine matrix (the default, see below);
* the discrete map ``f`` (one explicit Euler step over ``dt``), ``F = df/dx`` and the
  Hessians ``d2f_i/dx2``;
* the measurement model of Eq. 17 (two DSS angles, IRES roll and pitch), with the DSS
  sun vector in the corrected or in the printed form, ``H = dh/dx`` and ``d2h_i/dx2``;

and declares them as any model is declared (:func:`declaration`, :mod:`ehf.models.declare`),
one declaration per variant, whose generated code (after common-subexpression elimination)
the package ships as ``ehf/models/cbers2/_generated_<kinematics>_<dss>.py`` (run ``python -m
ehf.models.cbers2.derivation``). The package imports those files, so sympy is never needed at
run time; a test regenerates them and fails on any difference.

Units (``docs/model.md``): state ``x = [phi, theta, psi, eps_x, eps_y, eps_z]``
in deg and deg/h, gyro outputs ``u = [g_x, g_y, g_z]`` in deg/s, ``dt`` in s,
``omega0`` in rad/s, sun vector ``s`` (unit, orbital frame) dimensionless. The
deg->rad and h->s factors are carried explicitly, so products such as
``theta (g_z - eps_z)`` are formed in radians as Eq. 16 requires.

Kinematics, "derived" vs "printed"
----------------------------------
With the frames of the notes (x_o along the velocity, y_o along the negative orbit
normal, z_o to nadir, so the orbital frame turns at ``-omega0`` about y_o) and the
3-2-1 rotation ``C = R1(phi) R2(theta) R3(psi)`` -- the same ``C`` under which the
corrected Eq. 17 is the first-order sun vector -- the Euler rates are
``B(phi, theta) (g - eps - C [0, -omega0, 0])``. Expanded to first order in phi and
theta (psi kept exact, as Eq. 16 does), this gives::

    phi'   =  omega0 sin psi + (g_x - eps_x) + theta (g_z - eps_z)
    theta' =  omega0 cos psi + (g_y - eps_y) - phi   (g_z - eps_z)
    psi'   =  omega0 theta sin psi + (g_z - eps_z) + phi (g_y - eps_y)

Eq. 16 as printed differs in three places: ``-omega0 sin psi``, ``+phi (g_z - eps_z)``
and ``omega0 (phi cos psi - theta sin psi)``. The printed form is not the first-order
kinematics of any right-handed 3-2-1 convention with these frames (``derived_kinematics``
shows the expansion), so ``"derived"`` is the default and ``"printed"`` is kept as an
option for data recorded under the paper's own conventions.
"""

from __future__ import annotations

import sympy as sp

from ehf.models import attitude, codegen
from ehf.models.attitude import R1, R2, R3  # noqa: F401 -- the rotations of the 3-2-1 matrix

#: State, input and sun-vector symbols, in the units of the module docstring.
phi, theta, psi, eps_x, eps_y, eps_z = sp.symbols("phi theta psi eps_x eps_y eps_z", real=True)
g_x, g_y, g_z = sp.symbols("g_x g_y g_z", real=True)
s_x, s_y, s_z = sp.symbols("s_x s_y s_z", real=True)
dt, omega0 = sp.symbols("dt omega0", positive=True)

X = sp.Matrix([phi, theta, psi, eps_x, eps_y, eps_z])
U = sp.Matrix([g_x, g_y, g_z])
S0 = sp.Matrix([s_x, s_y, s_z])

DEG = sp.pi / 180          # rad per deg
HOUR = 3600                # s per h

from ehf.models.cbers2 import DSS1_AXIS_ANGLES, DSS2_CANT, DSS_FORMS, KINEMATICS  # noqa: E402


def _check(value, allowed, name):
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def attitude_matrix(ph=phi, th=theta, ps=psi):
    """Exact 3-2-1 direction cosine matrix ``C`` (orbital -> body), angles in rad."""
    return R1(ph) * R2(th) * R3(ps)


def derived_kinematics():
    """Euler rates from the exact 3-2-1 kinematics, expanded to first order in phi, theta.

    All quantities in rad and rad/s: ``phi, theta, psi`` are angles, ``g_*`` are the
    bias-free gyro rates (``g - eps``). Returns the 3-vector of Euler rates; this is the
    derivation behind ``continuous_field(kinematics="derived")``.
    """
    rates = sp.symbols("phidot thetadot psidot")
    # Body rate relative to the orbital frame, from the Euler rates (3-2-1 order).
    w_bo = (sp.Matrix([rates[0], 0, 0]) + R1(phi) * sp.Matrix([0, rates[1], 0])
            + R1(phi) * R2(theta) * sp.Matrix([0, 0, rates[2]]))
    B = sp.simplify(w_bo.jacobian(rates).inv())
    w_oi = sp.Matrix([0, -omega0, 0])          # orbital frame turns about -y_o
    euler_rates = B * (U - attitude_matrix() * w_oi)
    e = sp.Symbol("e")
    small = {phi: e * phi, theta: e * theta}
    return sp.Matrix([sp.expand(sp.series(r.subs(small), e, 0, 2).removeO().subs(e, 1))
                      for r in euler_rates])


def continuous_field(kinematics="derived"):
    """Right-hand side of Eq. 16 in the state's units (deg/s for angles, 0 for biases).

    Parameters
    ----------
    kinematics : {"derived", "printed"}
        ``"derived"``: first-order 3-2-1 kinematics (module docstring); ``"printed"``:
        Eq. 16 exactly as typeset in the paper.
    """
    _check(kinematics, KINEMATICS, "kinematics")
    ph, th, ps = DEG * phi, DEG * theta, DEG * psi                 # rad
    wx, wy, wz = (DEG * g_x - DEG * eps_x / HOUR,                   # bias-free rates, rad/s
                  DEG * g_y - DEG * eps_y / HOUR,
                  DEG * g_z - DEG * eps_z / HOUR)
    if kinematics == "printed":
        rates = [-omega0 * sp.sin(ps) + wx + th * wz,
                 omega0 * sp.cos(ps) + wy + ph * wz,
                 omega0 * (ph * sp.cos(ps) - th * sp.sin(ps)) + wz + ph * wy]
    else:
        rates = [omega0 * sp.sin(ps) + wx + th * wz,
                 omega0 * sp.cos(ps) + wy - ph * wz,
                 omega0 * th * sp.sin(ps) + wz + ph * wy]
    return sp.Matrix([sp.expand(r / DEG) for r in rates] + [0, 0, 0])  # deg/s; biases constant


def discrete_map(kinematics="derived"):
    """``f(x, u, dt)``: one explicit Euler step of Eq. 16 over ``dt``.

    Euler suffices: at 2 Hz the body turns ~0.03 deg per step, so the local truncation
    error (~1e-7 deg) is far below the small-angle error of Eq. 16 itself.
    """
    return X + dt * continuous_field(kinematics)


def sun_vector_body(dss="corrected"):
    """First-order sun vector in the body frame, Eq. 17 (angles converted to rad)."""
    _check(dss, DSS_FORMS, "dss")
    ph, th, ps = DEG * phi, DEG * theta, DEG * psi
    third = s_z - ph * s_y + (th * s_x if dss == "corrected" else -th * s_z)
    return sp.Matrix([s_x + ps * s_y - th * s_z,
                      s_y - ps * s_x + ph * s_z,
                      third])


def measurement(dss="corrected"):
    """``h(x, s)`` of Eq. 17 in deg: DSS1, DSS2, IRES roll, IRES pitch."""
    sb = sun_vector_body(dss)
    c60, c150 = (sp.cos(a * DEG) for a in DSS1_AXIS_ANGLES)
    y1 = sp.atan(-sb[1] / (sb[0] * c60 + sb[2] * c150)) / DEG
    y2 = DSS2_CANT + sp.atan(sb[0] / sb[2]) / DEG
    return sp.Matrix([y1, y2, phi, theta])


def hessians(vector):
    """List of the Hessians ``d2 v_i / dx2`` (each 6x6) of a column ``vector`` of expressions."""
    return [sp.hessian(v, X) for v in vector]


def expressions(kinematics="derived", dss="corrected"):
    """All model expressions, for display in notebooks and for code generation.

    Returns
    -------
    dict
        ``f`` (6x1), ``F`` (6x6), ``f_hessians`` (list of 6 6x6), ``h`` (4x1), ``H`` (4x6),
        ``h_hessians`` (list of 4 6x6), and ``field`` (the continuous Eq. 16).
    """
    f = discrete_map(kinematics)
    h = measurement(dss)
    return {"field": continuous_field(kinematics), "f": f, "F": f.jacobian(X),
            "f_hessians": hessians(f), "h": h, "H": h.jacobian(X), "h_hessians": hessians(h)}


# --------------------------------------------------------------------------- the declaration

#: The record's names of the gyro and sun-vector columns, which a declaration's inputs and
#: signals are named by (:data:`ehf.models.cbers2.GYRO`, :data:`ehf.models.cbers2.SUN`).
COLUMNS = dict(zip([g_x, g_y, g_z, s_x, s_y, s_z], sp.symbols("gx gy gz s0x s0y s0z", real=True)))


def declaration(kinematics="derived", dss="corrected"):
    """CBERS-2 as any model is declared (:func:`ehf.models.declare.declaration`): the
    discrete map of Eq. 16 and the measurements of Eq. 17 above, the state's units and
    labels, the orbital rate as a constant, the gyro and sun-vector columns as the input
    and the signals, and the sensor noise of :data:`ehf.models.cbers2.NOISE`.

    One declaration per variant, so that a run compiles only the variant it uses; the
    package ships their generated modules (:func:`generated_path`), so that importing the
    model needs no sympy.
    """
    from ehf.models import declare
    from ehf.models.cbers2 import (GYRO, MEASUREMENTS, NOISE, OMEGA0, STATE, STATE_UNITS, SUN,
                                   SYMBOLS)
    from ehf.models.cbers2.tuning import P0_SIGMA, PAPER

    _check(kinematics, KINEMATICS, "kinematics")
    _check(dss, DSS_FORMS, "dss")
    sigma0 = [P0_SIGMA[0]] * 3 + [P0_SIGMA[1]] * 3
    # Q = walk^2 dt: the gyro's angle and rate random walks per sqrt(s) (tuning.default_tuning)
    walk = [NOISE["gyro_arw"] / 60.0] * 3 + [NOISE["bias_rrw"] / 60.0] * 3
    states = [declare.State(sym, unit, sigma0=s0, walk=w, label=SYMBOLS[name], x0=v)
              for sym, name, unit, s0, w, v in zip(X, STATE, STATE_UNITS, sigma0, walk,
                                                   PAPER["x0"])]
    sym = {str(v): v for v in COLUMNS.values()}
    inputs = [declare.Input(sym[c], "deg/s") for c in GYRO]
    signals = [declare.Signal(sym[c], "1", range=(-1.0, 1.0)) for c in SUN]
    h = measurement(dss).subs(COLUMNS)
    # Each range is what Eq. 17's arctangent can give: DSS2 reads 24 deg + arctan(.).
    ranges = [(-90.0, 90.0), (DSS2_CANT - 90.0, DSS2_CANT + 90.0), (-90.0, 90.0), (-90.0, 90.0)]
    sigmas = [NOISE["dss_sigma"]] * 2 + [NOISE["ires_sigma"]] * 2
    measurements = [declare.Measurement(name, e, "deg", sigma=sg, range=r)
                    for name, e, sg, r in zip(MEASUREMENTS, h, sigmas, ranges)]
    return declare.declaration(
        "cbers2", states, measurements, step=list(discrete_map(kinematics).subs(COLUMNS)),
        inputs=inputs, signals=signals,
        constants=[declare.Constant(omega0, OMEGA0, "rad/s")], attitude=mekf_attitude(),
        doc=f"CBERS-2 (Silva, Kuga & Zanardi), Eq. 16 {kinematics}, Eq. 17 {dss} DSS form")


def generate_source(kinematics="derived", dss="corrected"):
    """Text of one variant's generated module (:func:`generated_path`)."""
    from ehf.models import declare
    return declare.generate_source(declaration(kinematics, dss))


def generated_path(kinematics="derived", dss="corrected"):
    """Path of one variant's generated module inside the installed package."""
    from pathlib import Path
    return Path(__file__).with_name(f"_generated_{kinematics}_{dss}.py")


# --------------------------------------------------------------------------- the MEKF model
#
# The multiplicative EKF (Lefferts, Markley & Shuster 1982; Markley & Crassidis 2014, ch. 6)
# keeps the attitude as a quaternion (ehf.filters.mekf); CBERS-2 declares its attitude
# (ehf.models.attitude.Attitude) with Eq. 17 written exactly with the attitude matrix, so that
# nothing but the MEKF's error is small.


def mekf_measurement():
    """Eq. 17 with the attitude matrix ``C`` (:data:`ehf.models.attitude.C`, orbital ->
    body), exact: DSS1 and DSS2 read the body-frame sun vector ``C s``, the IRES the exact
    3-2-1 roll and pitch of ``C`` (deg); in the record's column names."""
    C = attitude.C
    sb = C * S0.subs(COLUMNS)
    c60, c150 = (sp.cos(x * DEG) for x in DSS1_AXIS_ANGLES)
    y1 = sp.atan(-sb[1] / (sb[0] * c60 + sb[2] * c150)) / DEG
    y2 = DSS2_CANT + sp.atan(sb[0] / sb[2]) / DEG
    angles = attitude.euler_321(C)
    return sp.Matrix([y1, y2, angles[0], angles[1]])


def mekf_attitude():
    """CBERS-2's attitude declaration: the angles and biases of the state, the gyro, the
    orbital frame turning at ``-omega0`` about its y axis, Eq. 17 exact in ``C``."""
    gyro = [COLUMNS[g] for g in (g_x, g_y, g_z)]
    return attitude.Attitude(angles=(phi, theta, psi), biases=(eps_x, eps_y, eps_z),
                             rates=tuple(gyro), frame_rate=(0, -omega0, 0),
                             measurements=tuple(mekf_measurement()))


def main():
    for kin in KINEMATICS:
        for form in DSS_FORMS:
            path = generated_path(kin, form)
            path.write_text(generate_source(kin, form))
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
