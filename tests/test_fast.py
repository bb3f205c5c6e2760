"""The compiled engine (ehf.filters.fast) equals the reference engine (ehf.filters) to 1e-10.

Both run the same functions of ehf.core.recursion; what these tests guard is the compiled
Cholesky factor, the compiled model and the loop around them.
"""

import importlib.util

import numpy as np
import pytest

from ehf import data
from ehf.filters import registry
from ehf.runs.options import Options
from ehf.runs.pipeline import arrays, run_arrays
from ehf.core.recursion import FilterError
from ehf.models.cbers2.simulate import STRESS, simulate

pytestmark = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                reason="numba not installed")
FIELDS = ("x", "P_diag", "eq15_min_eig", "gamma_max", "gamma_used", "innovation")


@pytest.fixture(scope="module")
def default():
    return arrays(data.load(data.shipped("default")))


@pytest.fixture(scope="module")
def stress():
    return arrays(simulate(STRESS, duration=2400.0))


def assert_same(ref, fa, steps=slice(None), tol=1e-10):
    """The two runs agree to ``tol`` relative (a number, or one per step of ``steps``)."""
    for name in FIELDS:
        a, b = getattr(ref, name)[steps], getattr(fa, name)[steps]
        finite = np.isfinite(a)
        assert np.array_equal(finite, np.isfinite(b)), name
        if finite.any():                     # the EKF has no Eq. 15 values (NaN)
            t = np.broadcast_to(np.reshape(tol, (-1,) + (1,) * (a.ndim - 1)), a.shape)
            scale = np.maximum(1.0, np.abs(a[finite]))
            assert np.all(np.abs(a[finite] - b[finite]) / scale < t[finite]), name
    assert np.array_equal(ref.feasible[steps], fa.feasible[steps])


def _quick_or_slow(cases, quick):
    """``cases`` as pytest params, all but those whose id is in ``quick`` marked slow: each
    case runs the reference engine over a whole record (5-13 s), so the quick subset
    (``-m "not slow"``) keeps few of them (every policy's step is held equal quickly by
    tests/test_kernel.py) and the whole suite runs them all."""
    return [pytest.param(*values, id=case_id,
                         marks=() if case_id in quick else pytest.mark.slow)
            for case_id, values in cases]


EXTENDED = [f.name for f in registry.FILTERS if f.family == "extended"]
WHOLE_RECORD = [(f"{name}-{f}", (f, options)) for name, options in (
    ("si", Options(S_bar="si")), ("gamma=1e-3", Options(gamma=1e-3)),
    ("G=I", Options(G="I", gamma=1e-3)),
    ("diagonal S_bar", Options(gamma=1e-3, S_bar=(1, 1, 1, 0.5, 0.5, 0.5)))) for f in EXTENDED]


# The quick subset keeps the EKF's whole record; the SOEHF's equality is held quickly on
# the stress record (test_fast_equals_reference_on_the_stress_record), the rest here.
@pytest.mark.parametrize("filter,options", _quick_or_slow(
    WHOLE_RECORD, quick={"gamma=1e-3-ekf"}))
def test_fast_equals_reference_over_the_whole_shipped_record(default, filter, options):
    ref = run_arrays(default, filter, options, engine="numpy")
    fa = run_arrays(default, filter, options, engine="numba")
    assert_same(ref, fa)


# slow: each variant compiles its own loop; the quick subset holds the default variant's,
# and tests/test_model.py every variant's generated code
@pytest.mark.slow
@pytest.mark.parametrize("kinematics,dss", [("printed", "corrected"), ("derived", "printed")])
def test_fast_equals_reference_for_the_printed_equations(stress, kinematics, dss):
    options = Options(gamma=1e-3, kinematics=kinematics, dss=dss)
    assert_same(run_arrays(stress, "soehf", options, engine="numpy"),
                run_arrays(stress, "soehf", options, engine="numba"))


def test_fast_equals_reference_on_the_stress_record(stress):
    si = Options(S_bar="si")
    assert_same(run_arrays(stress, "soehf", si, engine="numpy"),
                run_arrays(stress, "soehf", si, engine="numba"))


@pytest.mark.slow
def test_bounded_gamma_branch_agrees_while_the_problem_is_well_conditioned(default):
    """With the paper's gamma, Eq. 15 fails from step 11 and the bound doubles P in the
    weakest direction at each such step: P reaches 1e4 (deg/h)^2 within 20 steps, and a
    rounding difference between the two paths grows with P (the two engines order their
    sums differently). So the paths must agree to ``1e-12`` relative times the growth of
    the largest diagonal entry of P so far (from 1e-12 at the start to about 2e-9 at the
    window's end; the largest difference seen was a tenth of that, 1.8e-10 at step 18 on
    an AMD EPYC), while P stays physical: every diagonal entry below 1e3 (a 1-sigma of
    about 30 deg or 30 deg/h), which includes the first bounded steps."""
    bound = Options(infeasible="bound")
    ref = run_arrays(default, "soehf", bound, engine="numpy")
    fa = run_arrays(default, "soehf", bound, engine="numba")
    end = int(np.argmax(ref.P_diag.max(axis=1) > 1e3))
    window = slice(0, end)
    assert (~ref.feasible[window]).sum() >= 5
    growth = np.maximum.accumulate(ref.P_diag[:end].max(axis=1)) / ref.P_diag[0].max()
    assert_same(ref, fa, window, tol=1e-12 * growth)


@pytest.mark.parametrize("filter", _quick_or_slow([(f, (f,)) for f in registry.HINF],
                                                  quick=set()))
def test_the_default_guard_at_the_paper_gamma_agrees_over_the_whole_record(default, filter):
    """The guard keeps P bounded, so the engines agree to rounding over the whole record,
    where the bound policy parts them after a few dozen steps."""
    ref = run_arrays(default, filter, engine="numpy")
    fa = run_arrays(default, filter, engine="numba")
    assert (ref.gamma_used == 0).mean() > 0.5            # the guard did act
    assert np.array_equal(ref.gamma_used == 0, fa.gamma_used == 0)
    assert np.max(np.abs(ref.x - fa.x)) < 1e-6
    assert np.max(np.abs(ref.P_diag - fa.P_diag) / ref.P_diag) < 1e-6


def test_fast_raise_policy_names_the_same_step(default):
    errors = []
    for engine in ("numpy", "numba"):
        with pytest.raises(FilterError, match="Eq. 15 fails at step") as info:
            run_arrays(default, "ehf", Options(infeasible="raise"), engine=engine)
        errors.append((info.value.step, str(info.value)))
    assert errors[0] == errors[1]


def test_fast_reports_progress_and_returns_the_final_state(default):
    from ehf.filters import fast
    options = Options()
    model, state = options.model(), options.initial_state()
    parameters = options.parameters("soehf", dt=0.5)
    calls = []
    result, final = fast.run(model, parameters, state, default.y, default.u, default.s,
                             default.dt, progress=lambda k, n: calls.append((k, n)))
    N = len(default.t)
    assert calls[0] == (0, N) and calls[-1] == (N, N) and len(calls) >= N // fast.CHUNK
    assert final.k == N and state.k == 0                  # the initial state is untouched
    # The final state continues the run: the next chunk from it equals the run in one go.
    half = N // 2
    first, middle = fast.run(model, parameters, state, default.y[:half], default.u[:half],
                             default.s[:half], default.dt[:half])
    second, _ = fast.run(model, parameters, middle, default.y[half:], default.u[half:],
                         default.s[half:], default.dt[half:])
    np.testing.assert_array_equal(np.vstack([first.x, second.x]), result.x)


def test_without_numba_auto_falls_back_with_a_warning(default, monkeypatch):
    from ehf.runs import options
    short = arrays(simulate(duration=60.0))
    expected = run_arrays(short, "ekf", engine="numpy")
    monkeypatch.setattr(options.importlib.util, "find_spec", lambda name: None)
    with pytest.warns(RuntimeWarning, match="numba is not installed"):
        got = run_arrays(short, "ekf", engine="auto")
    np.testing.assert_array_equal(got.x, expected.x)
    with pytest.raises(ImportError, match="pip install numba"):
        run_arrays(short, "ekf", engine="numba")
    with pytest.raises(ValueError, match="engine must be one of"):
        run_arrays(short, "ekf", engine="jax")


@pytest.mark.parametrize("engine", ["numpy", "numba"])
@pytest.mark.parametrize("R", [np.eye(3), np.eye(5)], ids=["3x3", "5x5"])
def test_both_engines_reject_an_R_of_the_wrong_shape_before_running(default, engine, R):
    """Before one engine read out of bounds (3x3) or silently accepted it (5x5)."""
    with pytest.raises(ValueError, match=r"the model has 6 states and 4 measurements"):
        run_arrays(default, "ekf", Options(R=R), engine=engine)


@pytest.mark.parametrize("weighting", ["identity", "attitude"])
def test_gamma_limit_is_the_largest_gamma_a_whole_run_survives(weighting):
    """A run at the limit keeps Eq. 15 at every step; one just above it fails. The
    per-step hint of a run (min gamma_max) is no such limit: it is far above it."""
    import ehf
    from ehf.runs.metrics import nominal_share
    record = data.load(data.shipped("default"))
    options = Options(S_bar=weighting)
    limit = ehf.gamma_limit(record, "ehf", options, rtol=0.01)
    a = arrays(record)
    at = run_arrays(a, "ehf", options.replace(gamma=limit, infeasible="raise"))
    assert at.feasible.all() and nominal_share(at.gamma_used, limit) == 1.0
    with pytest.raises(FilterError, match="Eq. 15 fails"):
        run_arrays(a, "ehf", options.replace(gamma=limit * 1.011, infeasible="raise"))
    hint = np.min(at.gamma_max)
    assert hint > 2 * limit


@pytest.mark.slow       # each model's loops compile anew (about 10-20 s each, once per machine)
@pytest.mark.parametrize("name", ["smallsat", "pendulum"])
@pytest.mark.parametrize("filter", ["ekf", "ehf", "soehf", "ukf"])
def test_both_engines_agree_on_every_shipped_declared_model(name, filter):
    """Every shipped model besides CBERS-2 (whose variants the tests above hold), through the
    same pipeline: the compiled loop bound to its generated code equals the reference
    engine (a short record: the loop is the same code at every step)."""
    from ehf.models import catalog
    m = catalog.get(name)
    a = arrays(data.validate(catalog.simulator(name)(seed=3, duration=60.0), model=m), model=m)
    options = Options(model_name=name, gamma=1e-4)
    ref = run_arrays(a, filter, options, engine="numpy")
    got = run_arrays(a, filter, options, engine="numba")
    for field in ("x", "P_diag", "innovation"):
        a, b = getattr(ref, field), getattr(got, field)
        finite = np.isfinite(a)
        assert finite.any() and np.array_equal(finite, np.isfinite(b)), field
        # rounding follows each component's own scale: a bias is estimated through
        # attitudes of tens of degrees, so its error is of their rounding, not its own
        scale = np.maximum(1.0, np.nanmax(np.abs(a), axis=0))
        assert np.all(np.abs(np.where(finite, a - b, 0.0)) <= 1e-9 * scale), field


def test_a_declared_linear_model_runs_compiled_as_the_reference_does():
    """The teaching model of the theorem's own case, declared (ehf.models.examples.linear),
    runs on the compiled engine with the reference engine's numbers."""
    from ehf.core import recursion
    from ehf.filters import extended, fast
    from ehf.models import examples
    F, H = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.0]])
    m = examples.linear(F, H)
    assert m.linear
    rng = np.random.default_rng(5)
    N = 300
    x, X = np.array([1.0, 0.2]), []
    for _ in range(N):
        X.append(x)
        x = F @ x + rng.normal(0, 0.01, 2)
    Y = np.array(X)[:, :1] + rng.normal(0, 0.1, (N, 1))
    Y[100:120] = np.nan
    U, S, DT = np.empty((N, 0)), np.empty((N, 0)), np.full(N, 0.1)
    P0, Q, R = m.default_tuning(0.1)
    for rung in ({}, {"hinf": True, "gamma": 0.05}, {"hinf": True, "second": True, "gamma": 0.05}):
        params = recursion.Parameters(Q=Q, R=R, **rung)
        state = recursion.State.initial([0.0, 0.0], P0)
        compiled, _ = fast.run(m, params, state, Y, U, S, DT)
        reference, _ = extended.run(m, params, state, Y, f_args=[((), 0.1)] * N,
                                    h_args=[((),)] * N)
        np.testing.assert_allclose(compiled.x, reference.x, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(compiled.P_diag, reference.P_diag, rtol=1e-10, atol=1e-13)
