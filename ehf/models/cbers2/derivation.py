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

from ehf.models import codegen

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


def R1(a):
    """Rotation of the frame by ``a`` about its x axis (passive, attitude convention)."""
    return sp.Matrix([[1, 0, 0], [0, sp.cos(a), sp.sin(a)], [0, -sp.sin(a), sp.cos(a)]])


def R2(a):
    """Rotation of the frame by ``a`` about its y axis."""
    return sp.Matrix([[sp.cos(a), 0, -sp.sin(a)], [0, 1, 0], [sp.sin(a), 0, sp.cos(a)]])


def R3(a):
    """Rotation of the frame by ``a`` about its z axis."""
    return sp.Matrix([[sp.cos(a), sp.sin(a), 0], [-sp.sin(a), sp.cos(a), 0], [0, 0, 1]])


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
        constants=[declare.Constant(omega0, OMEGA0, "rad/s")],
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
# keeps the attitude as a quaternion and estimates a three-component attitude error ``a``
# (deg) with the gyro-bias error ``db`` (deg/h). The true attitude matrix (orbital -> body) is
# ``C = R(a) C_hat`` with ``R(a) = exp(-[a x])`` (the rotation vector ``a``, to first order
# ``I - [a x]``, which is all a Jacobian at ``a = 0`` sees; 2x the Gibbs vector has the same
# first order). Nothing below expands in the attitude itself: the measurement model is the
# exact Eq. 17 geometry written with the attitude matrix, and the Jacobians are taken in the
# error only.

#: Attitude-error and bias-error symbols of the MEKF (deg, deg/h), its error state.
a_1, a_2, a_3, db_x, db_y, db_z = sp.symbols("a_1 a_2 a_3 db_x db_y db_z", real=True)
A_ERR = sp.Matrix([a_1, a_2, a_3])
DB_ERR = sp.Matrix([db_x, db_y, db_z])
#: The estimated attitude matrix C_hat (orbital -> body), entry by entry, and the estimated
#: sun vector in the body frame ``C_hat s``.
C_HAT = sp.Matrix(3, 3, sp.symbols("c_11 c_12 c_13 c_21 c_22 c_23 c_31 c_32 c_33", real=True))
SB_HAT = sp.Matrix(sp.symbols("b_x b_y b_z", real=True))
#: Estimated biases (deg/h) and the orbital rate in the estimated body frame (rad/s).
EPS_HAT = sp.Matrix([eps_x, eps_y, eps_z])
W_ORB = sp.Matrix(sp.symbols("o_x o_y o_z", real=True))


def skew(v):
    """``[v x]``: the matrix of the cross product ``v x (.)``."""
    return sp.Matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def error_rotation(a=A_ERR):
    """``R(a) = I - [a x]`` (a in deg): the attitude-error rotation to first order."""
    return sp.eye(3) - skew(DEG * a)


def euler_321(C):
    """Exact 3-2-1 angles (deg) of an attitude matrix ``C = R1(phi) R2(theta) R3(psi)``."""
    return sp.Matrix([sp.atan2(C[1, 2], C[2, 2]), -sp.asin(C[0, 2]),
                      sp.atan2(C[0, 1], C[0, 0])]) / DEG


def mekf_measurement():
    """Eq. 17 with the attitude matrix: ``h`` of the true attitude ``R(a) C_hat`` (deg).

    DSS1 and DSS2 read the exact body-frame sun vector ``R(a) C_hat s``; the IRES read the
    exact 3-2-1 roll and pitch of ``R(a) C_hat``. Nothing is small but ``a``.
    """
    sb = error_rotation() * SB_HAT
    C = error_rotation() * C_HAT
    c60, c150 = (sp.cos(x * DEG) for x in DSS1_AXIS_ANGLES)
    y1 = sp.atan(-sb[1] / (sb[0] * c60 + sb[2] * c150)) / DEG
    y2 = DSS2_CANT + sp.atan(sb[0] / sb[2]) / DEG
    angles = euler_321(C)
    return sp.Matrix([y1, y2, angles[0], angles[1]])


def _at_zero_error(expr):
    return expr.subs({a_1: 0, a_2: 0, a_3: 0, db_x: 0, db_y: 0, db_z: 0})


def mekf_H():
    """``dh/d(a, db)`` at zero error (4x6; the biases do not enter h)."""
    err = sp.Matrix.vstack(A_ERR, DB_ERR)
    return _at_zero_error(mekf_measurement().jacobian(err))


def mekf_euler_jacobian():
    """``d(phi, theta, psi)/da`` at zero error (3x3): maps the attitude error to Euler angles.

    It maps the MEKF's attitude-error covariance to the Euler-angle covariance the other
    filters report, to first order: ``P_euler = E P_a E^T``.
    """
    return _at_zero_error(euler_321(error_rotation() * C_HAT).jacobian(A_ERR))


def mekf_error_dynamics():
    """Continuous error dynamics ``d(a, db)/dt = A (a, db)`` in deg and deg/h (6x6).

    From ``C = R(a) C_hat``, the true kinematics ``dC/dt = -[w_bo x] C`` and the filter's
    ``dC_hat/dt = -[w_hat_bo x] C_hat``: ``dR/dt = -[w_bo x] R + R [w_hat_bo x]``, with the
    body rate relative to the orbital frame ``w_bo = g - eps - db - C w_oi``, its estimate
    ``w_hat_bo = g - eps - C_hat w_oi`` and ``o = C_hat w_oi`` (the orbital rate in the
    estimated body frame). With ``R = I - [a x]``, ``da/dt = vee(-dR/dt)``, linearised at
    zero error. The result, ``[[-[w_hat x], -I/3600], [0, 0]]`` with ``w_hat = g - eps`` the
    body rate w.r.t. inertial space, does not depend on the orbital rate: the error lives
    in the body frame (``tests/test_mekf.py`` checks the result).
    """
    Rm = error_rotation()
    w_hat = DEG * U - DEG * EPS_HAT / HOUR                   # rad/s, body w.r.t. inertial
    w_true = w_hat - DEG * DB_ERR / HOUR - Rm * W_ORB        # body w.r.t. orbital, true
    w_est = w_hat - W_ORB                                    # body w.r.t. orbital, estimated
    dR = -skew(w_true) * Rm + Rm * skew(w_est)
    skew_part = (dR - dR.T) / 2
    a_dot = -sp.Matrix([skew_part[2, 1], skew_part[0, 2], skew_part[1, 0]]) / DEG   # deg/s
    err = sp.Matrix.vstack(A_ERR, DB_ERR)
    top = _at_zero_error(sp.expand(a_dot).jacobian(err))
    return sp.Matrix.vstack(top.applyfunc(sp.simplify), sp.zeros(3, 6))


def mekf_expressions():
    """The MEKF model: ``h`` (4x1, at zero error), ``H`` (4x6), ``E`` (3x3), ``F`` (6x6).

    ``F = I + dt A`` is the error-state transition over one sample, one explicit Euler step
    of :func:`mekf_error_dynamics` like the discrete map of Eq. 16.
    """
    A = mekf_error_dynamics()
    return {"h": _at_zero_error(mekf_measurement()), "H": mekf_H(),
            "E": mekf_euler_jacobian(), "A": A, "F": sp.eye(6) + dt * A}


def generate_mekf_source():
    """Text of ``ehf/models/cbers2/_generated_mekf.py``: the MEKF's h, H, Euler Jacobian and F."""
    ex = mekf_expressions()
    unpack_c = [", ".join(str(c) for c in C_HAT) + " = " + ", ".join(
        f"C[{i}, {j}]" for i in range(3) for j in range(3))]
    unpack_b = ["b_x, b_y, b_z = sb[0], sb[1], sb[2]"]
    unpack_u = ["g_x, g_y, g_z = u[0], u[1], u[2]", "eps_x, eps_y, eps_z = eps[0], eps[1], eps[2]"]
    parts = [
        '"""Generated by ``python -m ehf.models.cbers2.derivation`` from ``ehf/models/cbers2/derivation.py``. Do not edit.',
        "",
        "The MEKF's model (``ehf.filters.mekf``): each function writes the non-zero entries of its",
        "result into ``out``, which the caller allocates and zeroes. ``C`` is the estimated",
        "attitude matrix (orbital -> body), ``sb = C s`` the estimated body-frame sun vector,",
        '``u`` the gyro (deg/s), ``eps`` the estimated biases (deg/h), ``dt`` in s."""',
        "",
        "import math",
        "", "",
        codegen.function_source("mekf_h", ["sb", "C"], unpack_b + unpack_c, codegen.entries(ex["h"]),
                         "Eq. 17 with the attitude matrix: measurement h (deg)."),
        "", "",
        codegen.function_source("mekf_H", ["sb", "C"], unpack_b + unpack_c, codegen.entries(ex["H"]),
                         "Jacobian of h in the error state (a, db) at zero error."),
        "", "",
        codegen.function_source("mekf_E", ["C"], unpack_c, codegen.entries(ex["E"]),
                         "Jacobian of the 3-2-1 Euler angles in the attitude error."),
        "", "",
        codegen.function_source("mekf_F", ["u", "eps", "dt"], unpack_u, codegen.entries(ex["F"]),
                         "Error-state transition I + dt A over one sample."),
    ]
    return "\n".join(parts) + "\n"


def generated_mekf_path():
    """Path of the generated MEKF module inside the installed package."""
    from pathlib import Path
    return Path(__file__).with_name("_generated_mekf.py")


def main():
    for kin in KINEMATICS:
        for form in DSS_FORMS:
            path = generated_path(kin, form)
            path.write_text(generate_source(kin, form))
            print(f"wrote {path}")
    path = generated_mekf_path()
    path.write_text(generate_mekf_source())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
