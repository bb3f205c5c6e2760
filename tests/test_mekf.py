"""The multiplicative EKF: its generated model, its quaternion algebra, and how it runs, on
CBERS-2 and on any model that declares an attitude (ehf.models.attitude)."""

import numpy as np
import pytest

from ehf.filters import mekf
from ehf.models import attitude, cbers2
from ehf.models.cbers2 import derivation, simulate as sim, tuning
from ehf.runs import metrics, pipeline
from ehf.runs.options import Options
from ehf.core.recursion import Parameters

RNG = np.random.default_rng(7)
#: The MEKF's functions bound to CBERS-2's default variant.
CB = mekf.bound(cbers2.model())


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def expm_skew(a):
    """exp(-[a x]) by Rodrigues' formula (a in rad)."""
    t = np.linalg.norm(a)
    K = skew(a / t)
    return np.eye(3) - np.sin(t) * K + (1 - np.cos(t)) * K @ K


def random_attitude(scale=40.0):
    return mekf.quat_from_euler(RNG.uniform(-scale, scale, 3))


def test_the_mekf_model_is_generated_from_cbers2s_attitude_declaration():
    """CBERS-2's MEKF functions are in each variant's generated module (checked current by
    tests/test_model.py), from the attitude it declares; the model says the MEKF runs it."""
    m = cbers2.model()
    assert m.attitude and m.generated.ATTITUDE
    d = derivation.declaration()
    assert d.attitude is not None and tuple(d.attitude.frame_rate) == (0, -derivation.omega0, 0)
    assert float(m.generated.MEKF_ANGLE) == pytest.approx(np.pi / 180)


def test_error_dynamics_are_the_textbook_ones():
    """da/dt = -[w x] a - db (Markley & Crassidis 2014, Eq. 6.60), whatever the reference
    frame's rate, in the units of the declaration (deg, deg/h; and rad, rad/s)."""
    import sympy as sp
    u = sp.Matrix(sp.symbols("u1:4", real=True))
    eps = sp.Matrix(sp.symbols("e1:4", real=True))
    for angle, bias, k_b in (("deg", "deg/h", sp.Rational(1, 3600)), ("rad", "rad/s", 1)):
        w = attitude.RATE_UNITS["deg/s"] * u - attitude.RATE_UNITS[bias] * eps   # rad/s
        A = attitude.error_dynamics(w, attitude.RATE_UNITS[bias], angle)
        expected = sp.zeros(6, 6)
        expected[:3, :3] = -attitude.skew(w)
        expected[:3, 3:] = -sp.eye(3) * k_b
        assert sp.simplify(A - expected) == sp.zeros(6, 6), angle


def test_quaternion_algebra():
    p, q = random_attitude(), random_attitude()
    A = mekf.attitude_matrix
    np.testing.assert_allclose(A(mekf.quat_multiply(p, q)), A(p) @ A(q), atol=1e-14)
    a = RNG.normal(0, 0.5, 3)
    np.testing.assert_allclose(A(mekf.quat_from_rotation(a)), expm_skew(a), atol=1e-14)
    angles = np.array([12.0, -35.0, 140.0])
    C = A(mekf.quat_from_euler(angles))
    np.testing.assert_allclose(C, sim.dcm(*np.radians(angles)[:, None])[0], atol=1e-14)
    np.testing.assert_allclose(mekf.euler_from_matrix(C), angles, atol=1e-12)


@pytest.mark.parametrize("scale", [2.0, 40.0])
def test_H_and_E_match_finite_differences_of_the_exact_model(scale):
    """H and E, from sympy at zero error, against central differences of the exact geometry
    under a rotation error R(a) = exp(-[a x]), at small and at large attitudes."""
    for _ in range(5):
        while True:
            q = random_attitude(scale)
            C = mekf.attitude_matrix(q)
            s = RNG.normal(size=3)
            s /= np.linalg.norm(s)
            sb = C @ s
            if sb[2] < -0.3 and abs(0.5 * sb[0] - 0.866 * sb[2]) > 0.3:
                break

        g, p = cbers2.model().generated, cbers2.model().p

        def h(a_deg):
            out = np.empty(4)
            g.mekf_h(expm_skew(np.radians(a_deg)) @ C, s, p, out)
            return out

        def euler(a_deg):
            return mekf.euler_from_matrix(expm_skew(np.radians(a_deg)) @ C)

        H = np.zeros((4, 6))
        g.mekf_H(C, s, p, H)
        E = CB.euler_transform(C)[:3, :3]
        step = 1e-4
        for j in range(3):
            e = np.zeros(3)
            e[j] = step
            np.testing.assert_allclose((h(e) - h(-e)) / (2 * step), H[:, j], atol=1e-6)
            np.testing.assert_allclose((euler(e) - euler(-e)) / (2 * step), E[:, j], atol=1e-6)
        assert np.all(H[:, 3:] == 0)
        at_C = np.empty(4)
        g.mekf_h(C, s, p, at_C)
        np.testing.assert_allclose(at_C[2:], mekf.euler_from_matrix(C)[:2], atol=1e-12)


def test_propagation_follows_the_true_attitude_with_true_rates():
    """With the true biases and no gyro noise, the exact quaternion kinematics track the
    simulator's attitude. What is left is the orbit plane's precession (2e-7 rad/s), which
    the model leaves out as Eq. 16 does: 0.014 deg over 1200 s."""
    a = pipeline.arrays(sim.simulate(sim.DEFAULT, gyro_arw=0.0, bias_rrw=0.0, duration=1200))
    q, b = mekf.quat_from_euler(a.truth[0, :3]), a.truth[0, 3:].copy()
    worst = 0.0
    for k in range(len(a.t) - 1):
        q = CB.kernel(q, b, np.eye(6), np.full(4, np.nan), a.u[k], a.dt[k], a.s[k],
                      cbers2.model().p, np.zeros((6, 6)), np.eye(4), np.inf)[1]
        err = mekf.euler_from_matrix(mekf.attitude_matrix(q)) - a.truth[k + 1, :3]
        worst = max(worst, np.abs(err).max())
    assert 0.005 < worst < 0.02


@pytest.fixture(scope="module")
def default_runs():
    a = pipeline.arrays(sim.simulate(sim.DEFAULT))
    return a, {f: pipeline.run_arrays(a, f, Options()) for f in ("ekf", "mekf")}


def test_mekf_agrees_with_the_ekf_on_the_default_record(default_runs):
    """Where the small-angle model is good (attitude within 0.3 deg of the orbital frame) the
    two filters are the same filter to first order: once both have converged (the second
    half of the record) they agree to 0.002 deg and 0.005 deg/h (measured: 2.3e-4 deg in yaw,
    7.8e-4 deg/h), far inside their errors against the truth (0.03 deg, 0.09 deg/h)."""
    a, res = default_runs
    w = metrics.converged_window(a.t)
    d = np.abs(res["mekf"].x[w] - res["ekf"].x[w]).max(axis=0)
    assert np.all(d[:3] < 0.002) and np.all(d[3:] < 0.005), d
    P_ratio = res["mekf"].P_diag[w] / res["ekf"].P_diag[w]
    assert np.all(np.abs(P_ratio - 1) < 0.05)
    for f in res:
        rmse = metrics.error_metrics(a.t, res[f].x, res[f].P_diag, a.truth)["rmse"].to_numpy()
        assert np.all(rmse[:3] < 0.05) and np.all(rmse[3:] < 0.2), (f, rmse)


def test_engines_agree():
    a = pipeline.arrays(sim.simulate(sim.STRESS, duration=400))
    o = Options()
    r_np = pipeline.run_arrays(a, "mekf", o, engine="numpy")
    r_nb = pipeline.run_arrays(a, "mekf", o, engine="numba")
    for f in ("x", "P_diag", "x_prior"):
        np.testing.assert_allclose(getattr(r_nb, f), getattr(r_np, f), rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(r_nb.rejected, r_np.rejected)
    np.testing.assert_allclose(r_nb.innovation, r_np.innovation, atol=1e-11)


def large_yaw_runs():
    a = pipeline.arrays(sim.simulate(sim.MISSPECIFIED["large_yaw"]))
    P0 = tuning.default_tuning(a.dt_nominal)[0]
    P0[2, 2] = 30.0**2                          # the filters are told their yaw is unknown
    o = Options(P0=P0)
    return a, {f: pipeline.run_arrays(a, f, o) for f in ("ekf", "mekf")}


def test_mekf_converges_from_30_degrees_of_yaw_where_the_euler_ekf_does_not():
    """30 deg of true yaw, x0 = 0 and P0's yaw sigma 30 deg, over one orbit. Both filters find
    the yaw from the gyros and the IRES before the DSS come into view (the orbit couples yaw
    into roll). Then the EKF's small-angle Eq. 17, wrong by ~1.3 deg in the DSS angles at
    30 deg of yaw, pulls it away: its second-half errors reach degrees. The MEKF's exact
    geometry keeps it converged (measured: psi RMSE 0.04 deg, largest angle error in the last
    quarter 0.07 deg)."""
    a, res = large_yaw_runs()
    w = metrics.converged_window(a.t)
    last = a.t >= a.t[0] + 0.75 * (a.t[-1] - a.t[0])
    err = {f: r.x - a.truth for f, r in res.items()}
    rmse = {f: np.sqrt(np.mean(e[w] ** 2, axis=0)) for f, e in err.items()}
    assert rmse["mekf"][2] < 0.1 and np.all(rmse["mekf"][:2] < 0.02)
    assert np.abs(err["mekf"][last, :3]).max() < 0.2
    assert np.all(rmse["mekf"][3:] < 0.3)
    # the Euler-angle EKF, honestly: it does not stay converged
    assert rmse["ekf"][2] > 1.0 and rmse["ekf"][0] > 1.0
    # before the DSS, both had found the yaw (gyrocompassing): the EKF's failure is Eq. 17's
    before = (a.t > 600) & (a.t < 1400)
    assert np.all(np.abs(err["ekf"][before, 2]) < 0.5)


def test_missing_measurements_and_the_gate():
    a = pipeline.arrays(sim.simulate(sim.DEFAULT, duration=120, arg_latitude0=110.0))
    y = a.y.copy()
    assert np.isfinite(y[:, :2]).all(), "both DSS in view in this window"
    y[10:20] = np.nan                           # nothing at all for 10 steps
    y[30, 0] += 10.0                            # a 10 deg outlier: 200 sigma
    p = Options().parameters("mekf", dt=a.dt_nominal)
    res, _ = mekf.run(None, p, Options().initial_state(), y, a.u, a.dt, a.s)
    assert np.all(np.isnan(res.innovation[10:20]))
    assert res.rejected[30, 0] and not res.rejected[30, 1:].any()
    assert res.rejected.sum() == 1
    assert np.isnan(res.innovation[30, 0]) and np.isfinite(res.innovation[30, 1:]).all()
    # propagation only over the gap: the covariance grows
    assert np.all(res.P_diag[19, :3] > res.P_diag[9, :3])


def test_refuses_hinf_parameters_and_bad_states():
    P0, Q, R = tuning.default_tuning(0.5)
    with pytest.raises(ValueError, match="Kalman filter"):
        mekf.run(None, Parameters(Q=Q, R=R, hinf=True, gamma=1e-3), mekf.MekfState.initial(
            np.zeros(6), P0), np.zeros((2, 4)), np.zeros((2, 3)), np.ones(2), np.ones((2, 3)))
    with pytest.raises(ValueError, match="6 values"):
        mekf.MekfState.initial(np.zeros(5), P0)


def test_compare_lines_the_mekf_up_with_the_others():
    record = sim.simulate(sim.DEFAULT, duration=200)
    estimates, met, results = pipeline.compare(record, ("ekf", "mekf"), Options())
    assert set(estimates["filter"]) == {"ekf", "mekf"}
    m = met[met["filter"] == "mekf"]
    assert list(m["state"]) == list(metrics.STATE) and (m["status"] == "ok").all()
    assert np.isfinite(m["nees"]).all() and np.isfinite(m["energy_ratio"]).all()


def test_the_slew_scenario_turns_the_body_and_the_gyros_see_it():
    """40 deg of yaw over 1800-2100 s; the exact kinematics driven by the (noise-free) gyros
    follow the truth through it, to the 2e-7 rad/s node precession left out."""
    record = sim.simulate(sim.SLEW, gyro_arw=0.0, bias_rrw=0.0, duration=2300.0)
    a = pipeline.arrays(record)
    k0, k1 = int(1750 / a.dt_nominal), int(2150 / a.dt_nominal)
    assert a.truth[k1, 2] - a.truth[k0, 2] == pytest.approx(40.0, abs=0.5)
    q, b = mekf.quat_from_euler(a.truth[k0, :3]), a.truth[k0, 3:].copy()
    worst = 0.0
    for k in range(k0, k1):
        q = CB.kernel(q, b, np.eye(6), np.full(4, np.nan), a.u[k], a.dt[k], a.s[k],
                      cbers2.model().p, np.zeros((6, 6)), np.eye(4), np.inf)[1]
        err = mekf.euler_from_matrix(mekf.attitude_matrix(q)) - a.truth[k + 1, :3]
        worst = max(worst, np.abs(err).max())
    assert worst < 0.01


def test_a_bridged_gap_runs_the_same_in_both_engines():
    """A 30 s telemetry gap is bridged in sub-steps (``ehf.runs.pipeline.arrays``), as for the
    other filters; P grows across it far more than over an ordinary step."""
    record = sim.simulate(sim.DEFAULT, duration=200.0)
    record = record[(record["t"] < 100.0) | (record["t"] >= 130.0)].reset_index(drop=True)
    a = pipeline.arrays(record)
    assert a.substeps.max() == 61
    r_np = pipeline.run_arrays(a, "mekf", Options(), engine="numpy")
    r_nb = pipeline.run_arrays(a, "mekf", Options(), engine="numba")
    np.testing.assert_allclose(r_nb.x, r_np.x, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(r_nb.P_diag, r_np.P_diag, rtol=1e-9)
    k = int(np.flatnonzero(a.substeps > 1)[0])
    gain = r_np.P_diag[k + 1, :3] - r_np.P_diag[k, :3]
    ordinary = np.abs(r_np.P_diag[k, :3] - r_np.P_diag[k - 1, :3])
    assert np.all(gain > 0) and np.all(gain > 10 * ordinary), (gain, ordinary)


@pytest.mark.slow       # smallsat's MEKF loop compiles (about 10 s, once per machine)
def test_the_mekf_runs_a_declared_model_with_an_attitude_on_both_engines():
    """The small satellite declares its attitude (an inertial reference, the magnetometer and
    sun sensor written with the attitude matrix): the MEKF runs it, its engines agree, and
    its attitude errors are those of the EKF on the same record (both about 0.02 deg)."""
    from ehf import data
    from ehf.models import catalog
    m = catalog.get("smallsat")
    assert m.attitude
    a = pipeline.arrays(data.load(data.shipped("default", "smallsat"), model=m), model=m)
    o = Options(model_name="smallsat")
    r_np = pipeline.run_arrays(a, "mekf", o, engine="numpy")
    r_nb = pipeline.run_arrays(a, "mekf", o, engine="numba")
    np.testing.assert_allclose(r_nb.x, r_np.x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(r_nb.P_diag, r_np.P_diag, rtol=1e-9, atol=1e-14)
    ekf = pipeline.run_arrays(a, "ekf", o)
    half = slice(len(a.t) // 2, None)
    rmse = {name: np.sqrt(np.mean((r.x[half] - a.truth[half]) ** 2, axis=0))
            for name, r in (("mekf", r_nb), ("ekf", ekf))}
    assert np.all(rmse["mekf"][:3] < 0.05), rmse
    assert np.all(rmse["mekf"][:3] < 1.5 * rmse["ekf"][:3]), rmse


def test_a_model_without_an_attitude_is_refused_in_one_line():
    from ehf.models import catalog
    m = catalog.get("pendulum")
    with pytest.raises(ValueError, match="declares none"):
        mekf.bound(m)
