"""A model's attitude, declared once, and what the multiplicative EKF derives from it.

A declared model (:mod:`ehf.models.declare`) whose state is a 3-2-1 Euler-angle attitude and
three gyro biases may say so with :class:`Attitude`; the MEKF (:mod:`ehf.filters.mekf`)
then runs it, keeping the attitude as a quaternion. The conventions are those of CBERS-2's
model and of Markley & Crassidis (*Fundamentals of Spacecraft Attitude Determination and
Control*, 2014, ch. 6):

* the attitude matrix ``C = R1(phi) R2(theta) R3(psi)`` maps the reference frame to the
  body (:func:`matrix_321`);
* the gyro measures the body's rate with respect to inertial space, in the body frame;
  the reference frame turns at ``frame_rate`` (in its own axes, rad/s) with respect to
  inertial space: zero for an inertial reference, ``[0, -omega0, 0]`` for CBERS-2's
  orbital frame;
* the MEKF's error is the attitude error ``a`` (in the angles' unit), with the true
  attitude ``R(a) C_hat`` and ``R(a) = exp(-[a x])``, and the bias error ``db`` (in the
  biases' unit).

From the declaration this module derives, with sympy, the MEKF's measurement ``h`` written
with the attitude matrix, its Jacobian in ``(a, db)`` at zero error, the Jacobian ``E`` of
the Euler angles in ``a``, the error transition ``F = I + dt A`` (:func:`error_dynamics`)
and the body rate from the gyro; :func:`sources` writes them into the model's generated
module. Nothing here runs at filter time.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ehf.models import codegen

#: rad per unit of the angles, and rad/s per unit of the rates and biases, that an attitude
#: may be declared in.
ANGLE_UNITS = {"deg": sp.pi / 180, "rad": sp.Integer(1)}
RATE_UNITS = {"deg/s": sp.pi / 180, "rad/s": sp.Integer(1), "deg/h": sp.pi / 180 / 3600,
              "rad/h": sp.Rational(1, 3600)}

#: The estimated attitude matrix (reference -> body), entry by entry: the symbols attitude
#: measurements are written in (:class:`Attitude`).
C = sp.Matrix(3, 3, sp.symbols("c_11 c_12 c_13 c_21 c_22 c_23 c_31 c_32 c_33", real=True))
#: The MEKF's error state: attitude error ``a`` and bias error ``db``.
A_ERR = sp.Matrix(sp.symbols("a_1 a_2 a_3", real=True))
DB_ERR = sp.Matrix(sp.symbols("db_1 db_2 db_3", real=True))
#: The reference frame's rate in the estimated body frame (rad/s): the error dynamics do
#: not depend on it (:func:`error_dynamics`).
W_REF = sp.Matrix(sp.symbols("o_x o_y o_z", real=True))
#: Names the generated code gives these symbols: a declared symbol may not be called so.
NAMES = tuple(str(s) for s in (*C, *A_ERR, *DB_ERR, *W_REF))


def R1(a):
    """Rotation of the frame by ``a`` (rad) about its x axis (passive, attitude convention)."""
    return sp.Matrix([[1, 0, 0], [0, sp.cos(a), sp.sin(a)], [0, -sp.sin(a), sp.cos(a)]])


def R2(a):
    """Rotation of the frame by ``a`` (rad) about its y axis."""
    return sp.Matrix([[sp.cos(a), 0, -sp.sin(a)], [0, 1, 0], [sp.sin(a), 0, sp.cos(a)]])


def R3(a):
    """Rotation of the frame by ``a`` (rad) about its z axis."""
    return sp.Matrix([[sp.cos(a), sp.sin(a), 0], [-sp.sin(a), sp.cos(a), 0], [0, 0, 1]])


def matrix_321(phi, theta, psi):
    """``C = R1(phi) R2(theta) R3(psi)`` (reference -> body), angles in rad."""
    return R1(phi) * R2(theta) * R3(psi)


def skew(v):
    """``[v x]``: the matrix of the cross product ``v x (.)``."""
    return sp.Matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def error_rotation(unit="deg", a=A_ERR):
    """``R(a) = I - [a x]`` (``a`` in ``unit``): the attitude-error rotation to first order,
    which is all a Jacobian at ``a = 0`` sees."""
    return sp.eye(3) - skew(ANGLE_UNITS[unit] * a)


def euler_321(M, unit="deg"):
    """Exact 3-2-1 angles (in ``unit``) of an attitude matrix ``M = R1 R2 R3``."""
    return sp.Matrix([sp.atan2(M[1, 2], M[2, 2]), -sp.asin(M[0, 2]),
                      sp.atan2(M[0, 1], M[0, 0])]) / ANGLE_UNITS[unit]


def error_dynamics(w_hat, bias_rate, unit="deg"):
    """Continuous error dynamics ``d(a, db)/dt = A (a, db)`` (6x6).

    ``w_hat`` is the estimated body rate w.r.t. inertial space (rad/s, a 3-vector of
    expressions), ``bias_rate`` the rad/s of one unit of bias, ``unit`` the angles' unit.
    From ``C = R(a) C_hat``, the true kinematics ``dC/dt = -[w_bo x] C`` and the filter's
    ``dC_hat/dt = -[w_hat_bo x] C_hat``: ``dR/dt = -[w_bo x] R + R [w_hat_bo x]``, with the
    body rate relative to the reference frame ``w_bo = w_hat - bias_rate db - C w_ref`` and
    its estimate ``w_hat_bo = w_hat - C_hat w_ref`` (``o = C_hat w_ref``, :data:`W_REF`).
    With ``R = I - [a x]``, ``da/dt = vee(-dR/dt)``, linearised at zero error. The result,
    ``[[-[w_hat x], -bias_rate / angle I], [0, 0]]``, does not depend on the reference
    frame's rate: the error lives in the body frame.
    """
    angle = ANGLE_UNITS[unit]
    Rm = error_rotation(unit)
    w_true = w_hat - bias_rate * DB_ERR - Rm * W_REF
    w_est = w_hat - W_REF
    dR = -skew(w_true) * Rm + Rm * skew(w_est)
    skew_part = (dR - dR.T) / 2
    a_dot = -sp.Matrix([skew_part[2, 1], skew_part[0, 2], skew_part[1, 0]]) / angle
    err = sp.Matrix.vstack(A_ERR, DB_ERR)
    top = _at_zero_error(sp.expand(a_dot).jacobian(err))
    return sp.Matrix.vstack(top.applyfunc(sp.simplify), sp.zeros(3, 6))


def _at_zero_error(expr):
    return expr.subs({s: 0 for s in (*A_ERR, *DB_ERR)})


@dataclass(frozen=True)
class Attitude:
    """That a declared model's state is an attitude and gyro biases, so that the MEKF runs it.

    Parameters
    ----------
    angles : three sympy Symbols
        The states that are the 3-2-1 Euler angles of the body w.r.t. the reference frame
        (:func:`matrix_321`), in deg or rad.
    biases : three sympy Symbols
        The states that are the gyro biases, in deg/h, deg/s, rad/s or rad/h. With
        ``angles`` they are the whole state, in that order.
    rates : three sympy Symbols
        The inputs that are the gyro's rates (body w.r.t. inertial space, body axes), in
        deg/s or rad/s; the body rate is ``rates - biases``.
    frame_rate : three expressions, optional
        The reference frame's rate w.r.t. inertial space in its own axes, rad/s, in the
        constants (default: an inertial reference).
    measurements : sequence of expressions, optional
        Each declared measurement written exactly with the attitude matrix :data:`C` (and
        the signals and constants), for the MEKF, which nothing limits to small angles.
        Default: the declared measurements with the angles replaced by the exact 3-2-1
        angles of ``C`` (:func:`euler_321`), exact where the declared ones are.
    """

    angles: tuple
    biases: tuple
    rates: tuple
    frame_rate: tuple = (0, 0, 0)
    measurements: tuple | None = None


def expressions(att, angle_unit, bias_unit, rate_unit, h, dt):
    """The MEKF's expressions for an attitude ``att`` (:class:`Attitude`) of units
    ``angle_unit``, ``bias_unit``, ``rate_unit``, the declared measurements ``h`` and the
    sample interval's symbol ``dt`` (:data:`ehf.models.declare.dt`).

    Returns
    -------
    dict
        ``h`` (m, in :data:`C`), ``H`` (m x 6 in ``(a, db)`` at zero error), ``E`` (3x3,
        ``d(angles)/da``), ``rate`` (the body rate w.r.t. inertial, rad/s), ``A`` and ``F``
        (6x6, ``F = I + dt A``), ``frame`` (the reference frame's rate, rad/s).
    """
    if att.measurements is not None:
        hC = sp.Matrix([sp.sympify(e) for e in att.measurements])
    else:
        hC = h.subs(dict(zip(att.angles, euler_321(C, angle_unit))), simultaneous=True)
    true = error_rotation(angle_unit) * C
    err = sp.Matrix.vstack(A_ERR, DB_ERR)
    H = _at_zero_error(hC.subs(dict(zip(C, true)), simultaneous=True).jacobian(err))
    E = _at_zero_error(euler_321(true, angle_unit).jacobian(A_ERR))
    rate = (RATE_UNITS[rate_unit] * sp.Matrix(att.rates)
            - RATE_UNITS[bias_unit] * sp.Matrix(att.biases))
    A = error_dynamics(rate, RATE_UNITS[bias_unit], angle_unit)
    return {"h": hC, "H": H, "E": E, "rate": rate, "A": A, "F": sp.eye(6) + dt * A,
            "frame": sp.Matrix([sp.sympify(e) for e in att.frame_rate])}


def sources(ex, biases, inputs, signals, constants, angle_unit):
    """The MEKF's functions of a model's generated module (:func:`expressions` ``ex``):

    ``mekf_h(C, s, p, out)``, ``mekf_H(C, s, p, out)``, ``mekf_E(C, out)``,
    ``mekf_rate(u, eps, p, out)``, ``mekf_F(u, eps, dt, p, out)``, ``mekf_frame(p, out)``,
    and ``MEKF_ANGLE``, rad per unit of the angles. ``biases``, ``inputs``, ``signals``,
    ``constants``: the names the code unpacks its arguments into.
    """
    printer = codegen.Printer({"fully_qualified_modules": True, "standard": "python3"})
    unpack_C = [", ".join(str(c) for c in C) + " = " + ", ".join(
        f"C[{i}, {j}]" for i in range(3) for j in range(3))]
    s_p = codegen.unpack(signals, "s") + codegen.unpack(constants, "p")
    u_eps = codegen.unpack(inputs, "u") + codegen.unpack(biases, "eps")
    p = codegen.unpack(constants, "p")
    parts = [f"MEKF_ANGLE = {printer.doprint(ANGLE_UNITS[angle_unit])}"]
    for name, args, unpack, key, doc in (
            ("mekf_h", ["C", "s", "p"], unpack_C + s_p, "h",
             "The MEKF's measurement h, written with the attitude matrix C."),
            ("mekf_H", ["C", "s", "p"], unpack_C + s_p, "H",
             "Jacobian of h in the error state (a, db) at zero error."),
            ("mekf_E", ["C"], unpack_C, "E",
             "Jacobian of the 3-2-1 Euler angles in the attitude error."),
            ("mekf_rate", ["u", "eps", "p"], u_eps + p, "rate",
             "The body rate w.r.t. inertial space from the gyro and the biases, rad/s."),
            ("mekf_F", ["u", "eps", "dt", "p"], u_eps + p, "F",
             "Error-state transition I + dt A over one sample."),
            ("mekf_frame", ["p"], p, "frame",
             "The reference frame's rate w.r.t. inertial space in its own axes, rad/s.")):
        parts += ["", "", codegen.function_source(name, args, unpack,
                                                  codegen.entries(ex[key]), doc,
                                                  returns=False)]
    return parts
