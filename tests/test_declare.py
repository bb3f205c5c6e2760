"""A model declared in sympy (ehf.models.declare): derived, generated, cached, checked, and
run by every extended filter on both engines."""

import importlib.util
import os

import numpy as np
import pytest
import sympy as sp

from ehf.core import recursion
from ehf.filters import extended
from ehf.models import declare

a, w, u1, s1, k = sp.symbols("a w u1 s1 k", real=True)


def pendulum(**changes):
    """A pendulum with a torque input, seen through the sine of its angle scaled by a signal."""
    kw = dict(states=[declare.State(a, "rad", sigma0=0.3, walk=1e-3),
                      declare.State(w, "rad/s", sigma0=0.3, walk=1e-2)],
              inputs=[declare.Input(u1, "rad/s^2")],
              signals=[declare.Signal(s1, "1")],
              constants=[declare.Constant(k, 9.81, "1/s^2")],
              rate=[w, -k * sp.sin(a) + u1],
              measurements=[declare.Measurement("bob_x", s1 * sp.sin(a), "1", sigma=0.02,
                                                range=(-2, 2)),
                            declare.Measurement("rate", w, "rad/s", sigma=0.05,
                                                range=(-10, 10))])
    kw.update(changes)
    return declare.model("pendulum_test", **kw)


def test_the_generated_functions_equal_the_sympy_expressions_at_random_points():
    m = pendulum()
    ex = m.expressions()
    syms = [a, w, u1, s1, k, declare.dt]
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u, s, dt = rng.normal(size=2), rng.normal(size=1), rng.normal(size=1), 0.1
        at = dict(zip(syms, [*x, *u, *s, 9.81, dt]))
        value = lambda e: float(e.subs(at))   # noqa: E731
        np.testing.assert_allclose(m.f(x, u, dt), [value(e) for e in ex["f"]], rtol=1e-13)
        np.testing.assert_allclose(m.F(x, u, dt), [[value(e) for e in row]
                                                   for row in ex["F"].tolist()], rtol=1e-13)
        np.testing.assert_allclose(m.h(x, s), [value(e) for e in ex["h"]], rtol=1e-13)
        np.testing.assert_allclose(m.H(x, s), [[value(e) for e in row]
                                               for row in ex["H"].tolist()], rtol=1e-13)
        np.testing.assert_allclose(m.f_hessians(x, u, dt),
                                   [[[value(e) for e in r] for r in H.tolist()]
                                    for H in ex["f_hessians"]], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(m.h_hessians(x, s),
                                   [[[value(e) for e in r] for r in H.tolist()]
                                    for H in ex["h_hessians"]], rtol=1e-13, atol=1e-15)
    # the derivatives themselves: F against a central difference of f
    x, u = np.array([0.4, -0.2]), np.array([0.1])
    e = 1e-6
    numeric = np.column_stack([(m.f(x + e * d, u, 0.1) - m.f(x - e * d, u, 0.1)) / (2 * e)
                               for d in np.eye(2)])
    np.testing.assert_allclose(m.F(x, u, 0.1), numeric, rtol=1e-8)


def test_the_generated_module_is_cached_and_regenerated_when_the_declaration_changes():
    first = pendulum()
    stamp = os.stat(first.source).st_mtime_ns
    again = pendulum()
    assert again.source == first.source and os.stat(again.source).st_mtime_ns == stamp
    changed = pendulum(rate=[w, -k * sp.sin(a) + 2 * u1])
    assert changed.source != first.source
    assert changed.f([0, 0], [1.0], 1.0)[1] == 2.0 and first.f([0, 0], [1.0], 1.0)[1] == 1.0


def test_a_model_of_zero_hessians_is_linear():
    x1, x2 = sp.symbols("x1 x2", real=True)
    lin = declare.model("lin_test", states=[declare.State(x1, "m"), declare.State(x2, "m/s")],
                        step=[x1 + declare.dt * x2, x2],
                        measurements=[declare.Measurement("pos", x1, "m", 0.1, (-1e3, 1e3))])
    assert lin.linear and not pendulum().linear


def test_default_tuning_follows_the_declared_noise():
    P0, Q, R = pendulum().default_tuning(0.5)
    np.testing.assert_allclose(np.diag(P0), [0.09, 0.09])
    np.testing.assert_allclose(np.diag(Q), [1e-6 * 0.5, 1e-4 * 0.5])
    np.testing.assert_allclose(np.diag(R), [0.02**2, 0.05**2])


BAD = {
    "depends on no state": dict(measurements=[declare.Measurement("bias", s1, "1", 0.1,
                                                                  (-1, 1))]),
    "has no unit": dict(states=[declare.State(a, ""), declare.State(w, "rad/s")]),
    "one the generated code uses": dict(constants=[declare.Constant(sp.Symbol("x"), 1.0, "1")]),
    "declared nowhere": dict(rate=[w, -k * sp.sin(a) + sp.Symbol("c")]),
    "2 components for 1 states": dict(states=[declare.State(a, "rad")]),
    "R is not positive definite": dict(R=np.diag([0.1, -0.1])),
    "P0 must be 2x2": dict(P0=np.eye(3)),
    "not twice differentiable": dict(rate=[w, -k * sp.Abs(a)]),
    "clashes with the record column 't'": dict(
        measurements=[declare.Measurement("t", a, "rad", 0.1, (-1, 1))]),
    "used twice": dict(measurements=[declare.Measurement("a_true", a, "rad", 0.1, (-1, 1))]),
    "noise of 'bob_x' must be a positive": dict(
        measurements=[declare.Measurement("bob_x", a, "rad", 0.0, (-1, 1))]),
    "constant k must be a finite number": dict(constants=[declare.Constant(k, "abc", "1")]),
    "needs a plausible range": dict(
        measurements=[declare.Measurement("bob_x", a, "rad", 0.1, None)]),
    "measurements take signals only": dict(
        measurements=[declare.Measurement("bob_x", a + u1, "rad", 0.1, (-1, 1))]),
}


@pytest.mark.parametrize("cause", BAD)
def test_a_bad_declaration_gets_one_line_naming_the_model_and_the_cause(cause):
    with pytest.raises(declare.DeclarationError) as err:
        pendulum(**BAD[cause])
    message = str(err.value)
    assert "\n" not in message and message.startswith("model 'pendulum_test': ")
    assert cause in message


def test_dynamics_given_twice_or_not_at_all_are_refused():
    with pytest.raises(declare.DeclarationError, match="give the dynamics once"):
        pendulum(step=[a, w])
    with pytest.raises(declare.DeclarationError, match="give the dynamics once"):
        pendulum(rate=None)


def _simulated(m, N=600, dt=0.05, seed=3):
    rng = np.random.default_rng(seed)
    U = 0.2 * np.sin(0.05 * np.arange(N))[:, None]
    S = np.ones((N, 1))
    x, X = np.array([0.6, 0.0]), []
    for j in range(N):
        X.append(x)
        x = m.f(x, U[j], dt)
    X = np.array(X)
    Y = np.column_stack([np.sin(X[:, 0]), X[:, 1]]) + rng.normal(0, [0.02, 0.05], (N, 2))
    Y[100:160, 0] = np.nan                     # a sensor that drops out
    return X, Y, U, S, np.full(N, dt)


RUNGS = {"ekf": {}, "ehf": dict(hinf=True, gamma=0.5),
         "soehf": dict(hinf=True, second=True, gamma=0.5)}


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
@pytest.mark.parametrize("rung", RUNGS)
def test_both_engines_agree_on_a_declared_model_and_the_filter_tracks_it(rung):
    from ehf.filters import fast
    m = pendulum()
    X, Y, U, S, DT = _simulated(m)
    P0, Q, R = m.default_tuning(DT[0])
    params = recursion.Parameters(Q=Q, R=R, **RUNGS[rung])
    state = recursion.State.initial([0.3, 0.1], P0)
    compiled, _ = fast.run(m, params, state, Y, U, S, DT)
    reference = extended.run(m, params, state, Y, f_args=list(zip(U, DT)),
                             h_args=[(s,) for s in S])[0]
    for name in ("x", "P_diag", "innovation"):
        ref, got = getattr(reference, name), getattr(compiled, name)
        finite = np.isfinite(ref)
        assert np.array_equal(finite, np.isfinite(got)), name
        np.testing.assert_allclose(got[finite], ref[finite], rtol=1e-9, atol=1e-12)
    assert np.isnan(compiled.innovation[100:160, 0]).all()
    # it estimates: after the first 50 steps the angle error is at the noise's level
    rmse = np.sqrt(np.mean((compiled.x[50:, 0] - X[50:, 0]) ** 2))
    assert rmse < 3 * 0.02


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
def test_the_compile_notice_knows_whether_a_declared_models_loop_is_cached():
    from ehf.filters import fast
    if fast.CACHE_DIR is None:
        pytest.skip("no writable cache directory")
    m = pendulum()
    fast.compiled_loop(m)(m.p, *_tiny_run_arguments(m))        # compiled, or loaded
    assert fast.compiled_before(m)
    unseen = pendulum(rate=[w, -k * sp.sin(a) + 3 * u1 + 0.123456789])   # never compiled
    assert not fast.compiled_before(unseen)


def _tiny_run_arguments(m):
    """The arguments after the model's constants of a compiled loop's call, for three steps."""
    from ehf.filters import fast
    X, Y, U, S, DT = _simulated(m, N=3)
    P0, Q, R = m.default_tuning(DT[0])
    p = recursion.Parameters(Q=Q, R=R)
    QS, NSUB, GQ, Q_gap = recursion.step_plan(None, None, 3, None, None, m.n)
    out = recursion.RunResult.empty(3, m.n, m.m)
    ws = recursion.workspace(m.n, m.m, *fast.hessian_entries(m))
    recursion.load(ws, np.zeros(m.n), P0, np.zeros((m.n, m.n)), np.zeros(m.n), Q=Q, R=R,
                   S_bar=p.S_bar, Q_gap=Q_gap)
    return (fast.Inputs(Y, U, S, DT, QS, NSUB, GQ), ws, p.config, np.full(m.m, np.nan), 0,
            fast.Outputs(*(getattr(out, f) for f in fast.Outputs._fields)), np.zeros(5))


@pytest.mark.slow       # a UKF loop for this model compiles (about 20 s, once per machine)
@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
def test_the_compiled_ukf_runs_a_declared_model_as_the_reference_does():
    from ehf.filters import ukf
    m = pendulum()
    X, Y, U, S, DT = _simulated(m)
    P0, Q, R = m.default_tuning(DT[0])
    params = recursion.Parameters(Q=Q, R=R)
    state = recursion.State.initial([0.3, 0.1], P0)
    args = dict(f_args=list(zip(U, DT)), h_args=[(s,) for s in S])
    compiled, _ = ukf.run(m, params, state, Y, engine="numba", **args)
    reference, _ = ukf.run(m, params, state, Y, engine="numpy", **args)
    np.testing.assert_allclose(compiled.x, reference.x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(compiled.P_diag, reference.P_diag, rtol=1e-12, atol=1e-14)


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
def test_the_compiled_engine_names_what_it_cannot_run():
    from ehf.filters import fast
    from ehf.models.examples import Pendulum
    params = recursion.Parameters(Q=np.eye(2), R=np.eye(1))
    with pytest.raises(ValueError, match="CBERS-2 and declared models"):
        fast.run(Pendulum(), params, recursion.State.initial([0, 0], np.eye(2)),
                 np.zeros((3, 1)), np.zeros((3, 0)), np.zeros((3, 0)), np.ones(3))


_TWO_LOOPS = """
import sys, numpy as np
from ehf.models import cbers2
from ehf.core import recursion
from ehf.filters import fast
from ehf.models.cbers2 import simulate as sim
from ehf.runs.pipeline import arrays
a = arrays(sim.simulate(sim.STRESS, duration=300.0))
for name in sys.argv[1:]:
    kin, dss = name.split("-")
    m = cbers2.model(kinematics=kin, dss=dss)
    P0, Q, R = m.default_tuning(0.5)
    res, _ = fast.run(m, recursion.Parameters(Q=Q, R=R), recursion.State.initial(a.truth[0], P0),
                      a.y, a.u, a.s, a.dt)
    print(name, repr(float(res.x[-1, 2])))
"""


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
def test_two_models_loops_compiled_in_two_processes_run_their_own_code_in_a_third(tmp_path):
    """Each model's compiled loop is named by its digest (ehf.core.loop.rebind): the loops
    of two CBERS-2 variants, compiled in two processes and loaded from the on-disk cache
    into a third, each call their own variant (with one name for both, the printed one ran
    the derived kinematics: the case that found it)."""
    import subprocess
    import sys
    script = tmp_path / "two.py"
    script.write_text(_TWO_LOOPS)
    env = dict(os.environ, EHF_CACHE_DIR=str(tmp_path / "cache"))

    def run(*names):
        done = subprocess.run([sys.executable, str(script), *names], capture_output=True,
                              text=True, env=env, timeout=600)
        assert done.returncode == 0, done.stderr
        return dict(line.split() for line in done.stdout.splitlines())

    alone = {**run("printed-corrected"), **run("derived-corrected")}   # one process each
    assert alone["printed-corrected"] != alone["derived-corrected"]
    assert run("derived-corrected", "printed-corrected") == alone      # both from the cache
