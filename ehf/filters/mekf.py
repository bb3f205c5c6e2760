"""The multiplicative extended Kalman filter (MEKF): quaternion attitude, no small angles.

The spacecraft-attitude standard (Lefferts, Markley & Shuster, "Kalman filtering for
spacecraft attitude estimation", JGCD 5(5), 1982; Markley & Crassidis, *Fundamentals of
Spacecraft Attitude Determination and Control*, 2014, ch. 6), fed the same data as the
Euler-angle filters and reported in their coordinates. It runs any model that declares an
attitude (:class:`ehf.models.attitude.Attitude`: a 3-2-1 attitude and three gyro biases
as its state, the gyro as its input): CBERS-2, whose case the text below describes, and
the small satellite of :mod:`ehf.models.smallsat`.

What it estimates
-----------------
* The attitude as a unit quaternion ``q`` of the body with respect to the *orbital* frame
  (the frame of Eq. 17 and of the state of :mod:`ehf.models.cbers2`), with the attitude matrix
  ``A(q) = (q4^2 - |e|^2) I + 2 e e^T - 2 q4 [e x]`` (Markley & Crassidis' convention,
  vector part ``e`` first, scalar ``q4`` last; ``A(p (x) q) = A(p) A(q)``).
* The gyro biases ``eps`` (deg/h), as the other filters.
* The filter's state of uncertainty is the six-component error ``(a, db)``: the attitude
  error ``a`` (deg), with true attitude ``A = R(a) A(q_hat)``, ``R(a) = exp(-[a x])`` (a
  rotation vector, in the body frame), and the bias error ``db`` (deg/h). ``P`` is the
  covariance of ``(a, db)``.

Model (:mod:`ehf.models.attitude`, generated into the model's module: ``mekf_h`` ... ``mekf_frame``)
-------------------------------------------------------------------------------------------------------
* **Propagation, exact for rates constant over the sample.** With ``w = g - eps`` the gyro
  rate w.r.t. inertial space (deg/s) and ``w_oi = [0, -omega0, 0]`` the orbital frame's rate
  in itself: ``A_k+1 = exp(-[w dt x]) A_k exp([w_oi dt x])``, i.e.
  ``q_k+1 = dq(w dt) (x) q_k (x) dq(-w_oi dt)``. No angle is assumed small; the node
  precession of the orbit plane is left out, as Eq. 16 leaves it out.
* **Error dynamics** (derived with sympy, :func:`ehf.models.attitude.error_dynamics`):
  ``da/dt = -[w x] a - db``, ``d(db)/dt = 0``; ``F = I + dt A`` over one sample.
* **Measurements**: Eq. 17's geometry written with the attitude matrix, exact: DSS1 and
  DSS2 from the body-frame sun vector ``A(q) s``, the IRES as the exact 3-2-1 roll and
  pitch of ``A(q)``. ``H`` is the Jacobian in ``(a, db)`` at zero error.
* **Update** with the available rows (NaN = missing), the innovation gate of the EKF
  (a row beyond ``gate`` predicted standard deviations ``sqrt(H P H^T + R)_ii`` is dropped
  and flagged), the Joseph form for P, then the multiplicative reset
  ``q <- dq(a) (x) q``, ``eps <- eps + db`` (P is not changed by the reset, to first order).
* **Weights**: the same P0, Q, R as the other filters (``ehf.runs.options.Options``). Q's angle
  part (gyro angle random walk) is white noise on the body rate, which is exactly where it
  acts on ``a``; P0 is given for the Euler angles and mapped to ``a`` at x0 with the
  inverse of the Euler Jacobian (the identity at x0 = 0). ``Q_gap`` (a bridged gap) is
  added to ``a`` as given.

What it reports, so that it lines up with the others
-----------------------------------------------------
``RunResult.x`` holds the filtered 3-2-1 Euler angles of ``A(q)`` (deg) and the biases
(deg/h); ``x_prior`` the predicted ones. ``P_diag`` is the diagonal of ``T P T^T`` with
``T = blockdiag(E, I)`` and ``E = d(phi, theta, psi)/da`` at the estimate: the attitude
error covariance mapped to Euler-angle covariance to first order (exact in the limit of
small errors; it grows without bound near theta = +-90 deg, where the Euler angles are
singular and the MEKF is not). The Eq. 15 columns are those of a Kalman filter, as for
:mod:`ehf.filters.ukf`.

Engines: the same functions run in Python (``engine="numpy"``, the reference, about 0.3 ms
per step) or compiled with numba (``engine="numba"``, :func:`compiled_loop`);
``tests/test_mekf.py`` checks that they agree.
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass

import numpy as np

from ehf.core import loop as record_loop, recursion
from ehf.core.recursion import Parameters, RunResult

__all__ = ["MekfState", "run", "step", "quat_multiply", "quat_from_rotation",
           "quat_from_euler", "attitude_matrix", "euler_from_matrix", "euler_transform"]

DEG = math.pi / 180.0
#: Status codes of :func:`kernel`: the one table of :mod:`ehf.core.recursion` (its NOT_PD is the
#: innovation covariance's, the only factor it takes).
OK, NOT_PD, NON_FINITE = recursion.OK, recursion.NOT_PD, recursion.NON_FINITE

# The functions below are written so that numba can compile them as they are (no np.ix_,
# no einsum, explicit loops for row selection): the numpy engine runs them in Python, the
# compiled engine (:func:`compiled_loop`) compiles the very same functions. Those that call
# the model (``_mh`` ... ``_mframe``, ``ANGLE``: its generated functions and the rad per unit of
# its angles) are templates, bound to one model by :func:`bound`.


def quat_multiply(p, q):
    """``p (x) q`` with ``A(p (x) q) = A(p) A(q)`` (vector part first, scalar last)."""
    out = np.empty(4)
    out[:3] = p[3] * q[:3] + q[3] * p[:3] - np.cross(p[:3], q[:3])
    out[3] = p[3] * q[3] - (p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
    return out


def quat_from_rotation(a):
    """Quaternion of the rotation vector ``a`` (rad, 3 floats): ``A(dq(a)) = exp(-[a x])``."""
    angle = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    out = np.empty(4)
    if angle < 1e-8:                      # sin(x/2)/x to second order
        c = 0.5 * (1.0 - angle * angle / 24.0)
    else:
        c = math.sin(0.5 * angle) / angle
    for i in range(3):
        out[i] = c * a[i]
    out[3] = math.cos(0.5 * angle)
    return out


def attitude_matrix(q):
    """``A(q)`` (orbital -> body) of a unit quaternion."""
    e1, e2, e3, q4 = q[0], q[1], q[2], q[3]
    d = q4 * q4 - (e1 * e1 + e2 * e2 + e3 * e3)
    C = np.empty((3, 3))
    C[0, 0] = d + 2 * e1 * e1
    C[0, 1] = 2 * (e1 * e2 + q4 * e3)
    C[0, 2] = 2 * (e1 * e3 - q4 * e2)
    C[1, 0] = 2 * (e2 * e1 - q4 * e3)
    C[1, 1] = d + 2 * e2 * e2
    C[1, 2] = 2 * (e2 * e3 + q4 * e1)
    C[2, 0] = 2 * (e3 * e1 + q4 * e2)
    C[2, 1] = 2 * (e3 * e2 - q4 * e1)
    C[2, 2] = d + 2 * e3 * e3
    return C


def euler_from_matrix(C, unit=DEG):
    """Exact 3-2-1 angles of ``C = R1(phi) R2(theta) R3(psi)``, in the angle ``unit``
    (rad per unit: deg by default)."""
    s = min(1.0, max(-1.0, C[0, 2]))
    out = np.empty(3)
    out[0] = math.atan2(C[1, 2], C[2, 2]) / unit
    out[1] = -math.asin(s) / unit
    out[2] = math.atan2(C[0, 1], C[0, 0]) / unit
    return out


def euler_transform(C):
    """``T = blockdiag(E, I)`` (6x6), ``E = d(phi, theta, psi)/da`` at ``C`` (generated)."""
    T = np.eye(6)
    E = np.zeros((3, 3))
    _mE(C, E)                             # noqa: F821 -- bound by bound()
    T[:3, :3] = E
    return T


def _select(rows, y, hx, H_full, R):
    """The residuals, H rows and R block of the measurement ``rows``."""
    n = rows.size
    res, H, Rr = np.empty(n), np.empty((n, 6)), np.empty((n, n))
    for i in range(n):
        res[i] = y[rows[i]] - hx[rows[i]]
        H[i] = H_full[rows[i]]
        for j in range(n):
            Rr[i, j] = R[rows[i], rows[j]]
    return res, H, Rr


def kernel(q, b, P, y, u, dt, s, p, Qk, R, gate):
    """One MEKF step on arrays (the equations of the module docstring), with the model's
    constants ``p`` (a template: :func:`bound` binds it to a model).

    Returns ``(status, q_next, b_post, P_next, x_post, P_diag, y_res, rejected)``; status
    :data:`OK`, :data:`NOT_PD` (the innovation covariance has no Cholesky factor) or
    :data:`NON_FINITE`.
    """
    m = y.size
    rejected = np.zeros(m, dtype=np.bool_)
    y_res = np.full(m, np.nan)
    rows = recursion.available_rows(y)
    C = attitude_matrix(q)
    q_post, b_post, P_post = q.copy(), b.copy(), P.copy()
    if rows.size > 0:
        hx = np.empty(m)
        _mh(C, s, p, hx)                                      # noqa: F821 -- bound
        H_full = np.zeros((m, 6))
        _mH(C, s, p, H_full)                                  # noqa: F821
        res, H, Rr = _select(rows, y, hx, H_full, R)
        if gate < np.inf:
            S = H @ P @ H.T + Rr
            rows = rows[recursion.gated(rows, res, np.diag(S).copy(), gate, rejected)]
            res, H, Rr = _select(rows, y, hx, H_full, R)
        if rows.size > 0:
            S = H @ P @ H.T + Rr
            L, ok = recursion.cholesky(0.5 * (S + S.T))
            if not ok:
                return (NOT_PD, q, b, P, np.full(6, np.nan), np.full(6, np.nan), y_res,
                        rejected)
            K = P @ np.ascontiguousarray(H.T) @ recursion.spd_inverse_from_factor(
                recursion.tril_inverse(L))
            dx = K @ res
            IKH = np.eye(6) - K @ H
            P_post = IKH @ P @ np.ascontiguousarray(IKH.T) + K @ Rr @ np.ascontiguousarray(K.T)
            P_post = 0.5 * (P_post + P_post.T)                 # Joseph form, symmetrised
            q_post = quat_multiply(quat_from_rotation(ANGLE * dx[:3]), q)   # noqa: F821
            q_post = q_post / math.sqrt(q_post @ q_post)      # multiplicative reset
            b_post = b + dx[3:]
            for i in range(rows.size):
                y_res[rows[i]] = res[i]
            C = attitude_matrix(q_post)
    T = euler_transform(C)
    x_post = np.empty(6)
    x_post[:3] = euler_from_matrix(C, ANGLE)                 # noqa: F821
    x_post[3:] = b_post
    TP = T @ P_post
    P_diag = np.empty(6)
    for i in range(6):
        P_diag[i] = TP[i] @ T[i]
    # Prediction: exact quaternion kinematics for rates constant over dt.
    w = np.empty(3)
    _mrate(u, b_post, p, w)                                  # noqa: F821 -- rad/s, w.r.t. inertial
    frame = np.zeros(3)
    _mframe(p, frame)                                        # noqa: F821 -- the reference's rate
    q_next = quat_multiply(quat_multiply(quat_from_rotation(w * dt), q_post),
                           quat_from_rotation(-frame * dt))
    q_next = q_next / math.sqrt(q_next @ q_next)
    F = np.zeros((6, 6))
    _mF(u, b_post, dt, p, F)                                 # noqa: F821
    P_next = F @ P_post @ np.ascontiguousarray(F.T) + Qk
    P_next = 0.5 * (P_next + P_next.T)
    finite = np.all(np.isfinite(q_next)) and np.all(np.isfinite(P_next)) and \
        np.all(np.isfinite(x_post))
    return (OK if finite else NON_FINITE, q_next, b_post, P_next, x_post, P_diag, y_res,
            rejected)


def quat_from_euler(angles, unit=DEG):
    """Quaternion of ``C = R1(phi) R2(theta) R3(psi)`` for 3-2-1 angles in the ``unit``
    (rad per unit: deg by default)."""
    phi, theta, psi = (unit * float(v) for v in angles)
    q = quat_from_rotation(np.array([phi, 0.0, 0.0]))
    q = quat_multiply(q, quat_from_rotation(np.array([0.0, theta, 0.0])))
    return quat_multiply(q, quat_from_rotation(np.array([0.0, 0.0, psi])))


@dataclass(frozen=True)
class MekfState:
    """The MEKF between steps: predicted quaternion ``q``, biases ``b`` (deg/h), the
    covariance ``P`` of the error ``(a, db)`` (deg, deg/h) and the step index ``k``."""

    q: np.ndarray
    b: np.ndarray
    P: np.ndarray
    k: int = 0

    @classmethod
    def initial(cls, x0, P0, model=None):
        """From the Euler-angle initial estimate ``x0`` and its P0 (as the other filters), in
        the units of ``model`` (default CBERS-2's)."""
        f = bound(model)
        x0 = recursion.finite_array(x0, "x0")
        if x0.shape != (6,):
            raise ValueError(f"x0 must have 6 values (three angles, three biases), got shape "
                             f"{x0.shape}")
        P0 = recursion.symmetric(P0, 6, "P0")
        q = quat_from_euler(x0[:3], f.angle)
        Ti = np.linalg.inv(f.euler_transform(attitude_matrix(q)))
        return cls(q=q, b=x0[3:].copy(), P=Ti @ P0 @ Ti.T)

    @classmethod
    def from_state(cls, state, model=None):
        """From an :class:`ehf.core.recursion.State` (what ``Options.initial_state`` makes)."""
        return cls.initial(state.x, state.P, model)

    def euler(self, model=None):
        """The state in the others' coordinates: 3-2-1 angles and biases (``model``'s units,
        default CBERS-2's: deg and deg/h)."""
        return np.concatenate([euler_from_matrix(attitude_matrix(self.q), bound(model).angle),
                               self.b])


class Bound:
    """The MEKF's functions bound to one model (:func:`bound`): ``kernel``,
    ``euler_transform``, the loop's template ``loop`` and the rad per unit of the angles."""

    def __init__(self, model):
        from ehf.core.loop import rebind
        g, tag = model.generated, model.generated.DIGEST
        self.model, self.angle = model, float(g.MEKF_ANGLE)
        names = {"_mh": g.mekf_h, "_mH": g.mekf_H, "_mE": g.mekf_E, "_mF": g.mekf_F,
                 "_mrate": g.mekf_rate, "_mframe": g.mekf_frame, "ANGLE": self.angle}
        self.euler_transform = rebind(euler_transform, names, tag)
        names["euler_transform"] = self.euler_transform
        self.kernel = rebind(kernel, names, tag)
        self.loop = rebind(_loop, {"kernel": self.kernel, "ANGLE": self.angle}, tag)
        self.generated = tuple(names[k] for k in ("_mh", "_mH", "_mE", "_mF", "_mrate",
                                                  "_mframe"))


_BOUND = {}


def bound(model=None):
    """The MEKF's functions bound to ``model`` (default CBERS-2's default variant), once per
    model; a ValueError where the model declares no attitude."""
    if model is None:
        from ehf.models import cbers2
        model = cbers2.model()
    if not getattr(model, "attitude", False):
        raise ValueError(f"the MEKF runs models that declare an attitude "
                         f"(ehf.models.attitude.Attitude); the model "
                         f"{getattr(model, 'name', type(model).__name__)!r} declares none")
    key = model.generated.DIGEST
    if key not in _BOUND:
        _BOUND[key] = Bound(model)
    return _BOUND[key]


def _check(parameters, state, m):
    if not isinstance(parameters, Parameters):
        raise ValueError(f"parameters must be an ehf.core.recursion.Parameters, got "
                         f"{type(parameters).__name__}")
    parameters.check_kalman("MEKF")
    parameters.check_model(6, m)
    if not isinstance(state, MekfState):
        raise ValueError(f"state must be an MekfState, got {type(state).__name__}")


def step(parameters, state, y, u, dt, s, model=None, q_scale=1.0, Q_extra=0.0):
    """One MEKF step: update the predicted ``state`` with ``y_k``, then predict step k+1.

    Parameters
    ----------
    parameters : ehf.core.recursion.Parameters
        Q, R and the gate (an EKF's).
    state : MekfState
    y : ndarray, (m,)
        The measurements (CBERS-2: dss1, dss2, ires_roll, ires_pitch in deg), NaN where
        missing.
    u : ndarray, (3,)
        Gyro, the mean rate over the interval (CBERS-2: deg/s).
    dt : float
        Interval to the next step, s.
    s : ndarray
        The model's signals (CBERS-2: the unit sun vector in the orbital frame).
    model : optional
        A model that declares an attitude (default CBERS-2's, :func:`bound`).
    q_scale, Q_extra : float, float or ndarray
        The step's process weight is ``q_scale Q + Q_extra``.

    Returns
    -------
    tuple
        ``(new_state, x_post, P_post_diag, y_res, rejected)`` with ``x_post`` and the
        diagonal of the covariance in the Euler coordinates (module docstring).
    """
    f = bound(model)
    p, k = parameters, state.k
    y = np.asarray(y, dtype=float)
    if y.shape != (p.m,) or np.any(np.isinf(y)):
        raise ValueError(f"step {k}: y must be {p.m} finite values or NaN, got {y}")
    Qk = q_scale * p.Q + Q_extra
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        status, q, b, P, x_post, P_diag, y_res, rejected = f.kernel(
            state.q, state.b, state.P, y, np.asarray(u, dtype=float), float(dt),
            np.asarray(s, dtype=float), f.model.p, np.ascontiguousarray(Qk, dtype=float),
            p.R, p.gate)
    _raise(status, k)
    return MekfState(q=q, b=b, P=P, k=k + 1), x_post, P_diag, y_res, rejected


def _raise(status, k):
    """The FilterError of a status code of :func:`kernel` at step k (nothing for OK)."""
    if status != OK:
        recursion.raise_failure(status, k, recursion.INNOVATION_MATRIX, np.nan, 0.0, np.nan)


def _loop(inp, W, gate, p, q, b, P, memory, out, info):
    """The record loop: :func:`kernel` at every (sub-)step of the record ``inp``
    (:data:`ehf.filters.fast.Inputs`) with the weights ``W`` (:data:`ehf.filters.fast.Weights`)
    and the model's constants ``p``, writing ``out`` (:data:`ehf.filters.fast.Outputs`);
    stops at a failure with ``info = (status, step)``. ``q, b, P`` and the gate's memory
    ``memory`` are advanced in place (:func:`ehf.core.recursion.recover_from_lockout`)."""
    nothing = np.full(inp.Y.shape[1], np.nan)
    for j in range(inp.Y.shape[0]):
        for i in range(inp.NSUB[j]):
            Qj = inp.QS[j] * W.Q + recursion.gap_weight(i, inp.GQ[j], W.Q_gap)
            y = inp.Y[j] if i == 0 else nothing
            if i == 0:
                out.x_prior[j, :3] = euler_from_matrix(attitude_matrix(q), ANGLE)  # noqa: F821
                out.x_prior[j, 3:] = b
            status, q_n, b_n, P_n, x_post, P_diag, y_res, rejected = kernel(
                q, b, P, y, inp.U[j], inp.DT[j], inp.S[j], p, Qj, W.R, gate)
            if status != OK:
                info[0], info[1] = status, j
                return
            if i == 0:
                out.x[j] = x_post
                out.P_diag[j] = P_diag
                out.innovation[j] = y_res
                out.rejected[j] = rejected
            q[:] = q_n
            b[:] = b_n
            P[:] = P_n
            if i == 0:
                out.widened[j] = recursion.recover_from_lockout(P, memory, y, rejected)
    info[0], info[1] = OK, inp.Y.shape[0]


_COMPILED = {}
_LOCK = threading.Lock()


def compiled_loop(model=None):
    """:func:`_loop` compiled with numba for ``model`` (default CBERS-2's; the same
    functions, :func:`bound` to it; built once per process and model).

    The compiled code is cached beside :mod:`ehf.filters.fast`'s, in a directory keyed by
    the sources it is compiled from (this module, the model's generated module and
    :mod:`ehf.core.recursion`).
    """
    f = bound(model)
    key = f.model.generated.DIGEST
    with _LOCK:                            # the ladder's threads may ask at once
        if key not in _COMPILED:
            _COMPILED[key] = _compile(f)
    return _COMPILED[key]


def _compile(f):
    from ehf.core import kernel as twins
    from ehf.filters import fast                     # the compiled overloads of ehf.core.recursion

    for fn in f.generated:
        twins.jitable(fn)                # fills its buffer, returns nothing
    for fn in (quat_multiply, quat_from_rotation, attitude_matrix, euler_from_matrix, _select,
               f.euler_transform, f.kernel):
        twins.jitable(fn, nogil=True)
    return fast.cached_njit(f.loop, "mekf", (f.model.generated, recursion,
                                             sys.modules[__name__]))


def run(model, parameters, state, ys, us, dts, ss, q_scale=None, substeps=None,
        gap_q=None, Q_gap=None, progress=None, *, engine="numpy"):
    """Run the MEKF over a record; the contract of :func:`ehf.filters.run`.

    Parameters
    ----------
    model : object
        A model that declares an attitude (:class:`ehf.models.attitude.Attitude`; CBERS-2,
        smallsat), or None for CBERS-2's default variant.
    parameters : ehf.core.recursion.Parameters
        ``Parameters(Q=Q, R=R, gate=gate)`` (an EKF's; ``hinf=True`` is refused).
    state : MekfState or ehf.core.recursion.State
        The initial state; an Euler-angle ``State`` is converted (:meth:`MekfState.from_state`).
    ys : array_like, (N, m)
        Measurements, NaN where missing.
    us, ss : array_like, (N, 3) and (N, signals)
        Gyro and signals (CBERS-2: deg/s and the sun vector in the orbital frame) of each step.
    dts : array_like, (N,)
        Interval of each (sub-)step, s.
    q_scale, substeps, gap_q, Q_gap : array_like, optional
        As :func:`ehf.filters.run` (:func:`ehf.core.recursion.step_plan`).
    progress : callable, optional
        ``progress(k, N)`` about every 2 % of the record and at the end (numpy engine;
        the compiled one reports every 4096 steps).
    engine : {"numpy", "numba"}
        The same functions run in Python or compiled (:func:`compiled_loop`).

    Returns
    -------
    result : ehf.core.recursion.RunResult
        In the Euler coordinates of the other filters (module docstring).
    final : MekfState

    Raises
    ------
    FilterError
        The filter diverged; ``exc.partial`` holds the steps before the failing one.
    """
    f = bound(model)
    model, m = f.model, f.model.m
    if isinstance(state, recursion.State):
        state = MekfState.from_state(state, model)
    _check(parameters, state, m)
    ys, _, _, q_scale, substeps, gap_q, Q_gap = recursion.record_inputs(
        parameters, ys, None, None, q_scale, substeps, gap_q, Q_gap)
    N = ys.shape[0]
    us = recursion.finite_array(us, "us").reshape(N, 3)
    ss = recursion.finite_array(ss, "ss").reshape(N, len(model.signals))
    dts = recursion.finite_array(dts, "dts").reshape(N)
    out = RunResult.kalman(N, 6, m)
    if engine == "numba":
        compiled = compiled_loop(model)
        q, b, P = state.q.copy(), state.b.copy(), np.array(state.P)
        memory = recursion.gate_memory(m)
        info = np.zeros(2, dtype=np.int64)
        from ehf.filters import fast
        W = fast.weights(parameters, Q_gap)
        Y, U, DT, S = (np.ascontiguousarray(a) for a in (ys, us, dts, ss))

        for sl in record_loop.chunks(N, progress, substeps):
            compiled(fast.Inputs(Y[sl], U[sl], S[sl], DT[sl], q_scale[sl], substeps[sl],
                                 gap_q[sl]), W, float(parameters.gate), model.p, q, b, P,
                     memory, fast.Outputs(*(getattr(out, f)[sl] for f in fast.Outputs._fields)), info)
            if info[0] != OK:
                k = state.k + sl.start + int(info[1])
                record_loop.raise_with_partial(lambda: _raise(int(info[0]), k), out,
                                               k - state.k)
        return out, MekfState(q=q, b=b, P=P, k=state.k + N)
    elif engine != "numpy":
        raise ValueError(f"engine must be 'numpy' or 'numba', got {engine!r}")
    nothing = np.full(m, np.nan)
    now = [state]
    memory = recursion.gate_memory(m)

    def first(k):
        out.x_prior[k] = now[0].euler(model)
        now[0], out.x[k], out.P_diag[k], out.innovation[k], out.rejected[k] = step(
            parameters, now[0], ys[k], us[k], dts[k], ss[k], model, q_scale[k],
            recursion.gap_weight(0, gap_q[k], Q_gap))
        out.widened[k] = recursion.recover_from_lockout(now[0].P, memory, ys[k],
                                                        out.rejected[k])

    def rest(k, i):
        now[0] = step(parameters, now[0], nothing, us[k], dts[k], ss[k], model, q_scale[k],
                      recursion.gap_weight(i, gap_q[k], Q_gap))[0]

    record_loop.drive(N, substeps, out, first, rest, progress)
    return out, now[0]
