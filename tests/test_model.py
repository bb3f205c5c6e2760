"""The CBERS-2 model: generated code, derivatives, DSS forms, kinematics."""

import numpy as np
import pytest

from ehf.models import cbers2
from ehf.models.cbers2 import derivation

RNG = np.random.default_rng(12)
VARIANTS = [(k, d) for k in derivation.KINEMATICS for d in derivation.DSS_FORMS]


def random_states(n=20):
    """States within a few degrees of nominal and biases around the paper's x0."""
    att = RNG.uniform(-5, 5, (n, 3))
    bias = np.array([5.76, 4.64, 2.68]) + RNG.uniform(-3, 3, (n, 3))
    return np.hstack([att, bias])


def random_sun(n=20):
    """Unit sun vectors that keep both DSS denominators of Eq. 17 away from zero."""
    out = []
    while len(out) < n:
        s = RNG.normal(size=3)
        s /= np.linalg.norm(s)
        if s[2] < -0.3 and abs(0.5 * s[0] - 0.866 * s[2]) > 0.3:
            out.append(s)
    return np.array(out)


def random_gyro(n=20):
    return np.column_stack([RNG.normal(0, 0.01, n), -np.degrees(cbers2.OMEGA0)
                            + RNG.normal(0, 0.01, n), RNG.normal(0, 0.01, n)])


def central_jacobian(fun, x, h=1e-5):
    cols = [(fun(x + h * e) - fun(x - h * e)) / (2 * h) for e in np.eye(x.size)]
    return np.array(cols).T


def assert_close(a, b, rel=1e-6):
    scale = max(np.abs(b).max(), 1e-12)
    assert np.abs(a - b).max() <= rel * scale, (np.abs(a - b).max(), scale)


def test_numeric_model_imports_without_sympy():
    """The generated code is what runs: importing the model never re-derives it."""
    import subprocess
    import sys
    code = "import sys, ehf.models.cbers2, ehf.filters; print('sympy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("kinematics,dss", VARIANTS)
def test_generated_code_is_current(kinematics, dss):
    """Each committed ehf/models/cbers2/_generated_<kinematics>_<dss>.py is exactly what the
    declaration of that variant generates (ehf.models.declare), and what the model runs."""
    path = derivation.generated_path(kinematics, dss)
    assert path.read_text() == derivation.generate_source(kinematics, dss)
    assert cbers2.model(dss=dss, kinematics=kinematics).source == path


def test_each_variant_is_a_declaration_of_the_model_the_package_runs():
    """CBERS-2 is declared as any model is: the declaration names the record's columns and
    units, and a model made from it (generated into the cache, not the shipped file) gives
    the shipped model's numbers to the bit."""
    from ehf.models import declare
    for kinematics, dss in VARIANTS:
        d = derivation.declaration(kinematics, dss)
        shipped = cbers2.model(dss=dss, kinematics=kinematics)
        declared = declare.from_declaration(d)
        assert declared.state == shipped.state and declared.inputs == shipped.inputs
        assert declared.signals == shipped.signals
        assert declared.measurements == shipped.measurements
        assert declared.state_units == shipped.state_units
        assert declared.generated.DIGEST == shipped.generated.DIGEST
        for x, u, s in zip(random_states(5), random_gyro(5), random_sun(5)):
            for role, args in (("f", (x, u, 0.5)), ("F", (x, u, 0.5)),
                               ("f_hessians", (x, u, 0.5)), ("h", (x, s)), ("H", (x, s)),
                               ("h_hessians", (x, s))):
                assert np.array_equal(getattr(declared, role)(*args),
                                      getattr(shipped, role)(*args)), (kinematics, dss, role)


@pytest.mark.parametrize("kinematics,dss", VARIANTS)
def test_jacobians_and_hessians_match_finite_differences(kinematics, dss):
    m = cbers2.model(dss=dss, kinematics=kinematics)
    dt = 0.5
    for x, u, s in zip(random_states(), random_gyro(), random_sun()):
        assert_close(m.F(x, u, dt), central_jacobian(lambda z: m.f(z, u, dt), x))
        assert_close(m.H(x, s), central_jacobian(lambda z: m.h(z, s), x))
        # A larger step for the Hessians: F has unit diagonal entries, whose rounding
        # would swamp differences of the ~1e-5 second derivatives at h = 1e-5.
        fd_fH = np.array([central_jacobian(lambda z: m.F(z, u, dt)[i], x, h=1e-2)
                          for i in range(6)])
        fd_hH = np.array([central_jacobian(lambda z: m.H(z, s)[i], x, h=1e-4)
                          for i in range(4)])
        assert_close(m.f_hessians(x, u, dt), fd_fH)
        assert_close(m.h_hessians(x, s), fd_hH)


def test_shapes_and_input_checks():
    m = cbers2.model()
    x, u, s = random_states(1)[0], random_gyro(1)[0], random_sun(1)[0]
    assert m.f(x, u, 0.5).shape == (6,)
    assert m.F(x, u, 0.5).shape == (6, 6)
    assert m.f_hessians(x, u, 0.5).shape == (6, 6, 6)
    assert m.h(x, s).shape == (4,)
    assert m.H(x, s).shape == (4, 6)
    assert m.h_hessians(x, s).shape == (4, 6, 6)
    with pytest.raises(ValueError, match="x must have shape"):
        m.f(x[:5], u, 0.5)
    with pytest.raises(ValueError, match="dss must be"):
        cbers2.model(dss="typo")
    with pytest.raises(ValueError, match="kinematics must be"):
        cbers2.model(kinematics="typo")


def test_printed_and_corrected_dss_differ_only_in_the_third_sun_component():
    """Printed Eq. 17 uses -theta S0z where the first-order rotation gives +theta S0x."""
    corrected = derivation.sun_vector_body("corrected")
    printed = derivation.sun_vector_body("printed")
    diff = (corrected - printed).applyfunc(lambda e: e.simplify())
    th = derivation.DEG * derivation.theta
    assert diff[0] == 0 and diff[1] == 0
    assert (diff[2] - th * (derivation.s_x + derivation.s_z)).simplify() == 0
    # Numerically: identical at theta = 0, different DSS readings at theta != 0.
    mc, mp = cbers2.model(dss="corrected"), cbers2.model(dss="printed")
    s = random_sun(1)[0]
    x = np.array([0.3, 0.0, -0.4, 5.76, 4.64, 2.68])
    np.testing.assert_allclose(mc.h(x, s), mp.h(x, s), rtol=0, atol=1e-12)
    x[1] = 1.0
    delta = mc.h(x, s) - mp.h(x, s)
    assert abs(delta[0]) > 1e-3 and abs(delta[1]) > 1e-3
    assert delta[2] == 0 and delta[3] == 0            # IRES rows are the same


def test_corrected_sun_vector_is_the_first_order_rotation():
    """The corrected Eq. 17 is C(phi, theta, psi) S0 to first order in the angles."""
    from ehf.models.cbers2.simulate import dcm
    s = random_sun(1)[0]
    a = np.deg2rad([0.2, -0.3, 0.25])
    exact = dcm(a[None, 0], a[None, 1], a[None, 2])[0] @ s
    sb = derivation.sun_vector_body("corrected")
    subs = dict(zip(derivation.X[:3], np.degrees(a)))
    subs.update(zip(derivation.S0, s))
    first = np.array([float(v.subs(subs)) for v in sb])
    assert np.abs(first - exact).max() < 2 * np.abs(a).max() ** 2     # second-order residual


def test_derived_kinematics_is_the_symbolic_expansion():
    """The "derived" Eq. 16 in ehf.models.cbers2.derivation equals the expansion of the exact 3-2-1 kinematics."""
    import sympy as sp
    d = derivation
    expansion = d.derived_kinematics()         # rad, rad/s, g meaning g - eps
    field = d.continuous_field("derived")[:3, 0]
    rad = {d.phi: d.phi / d.DEG, d.theta: d.theta / d.DEG, d.psi: d.psi / d.DEG,
           d.eps_x: 0, d.eps_y: 0, d.eps_z: 0,
           d.g_x: d.g_x / d.DEG, d.g_y: d.g_y / d.DEG, d.g_z: d.g_z / d.DEG}
    for r_field, r_exp in zip(field, expansion):
        assert sp.simplify(r_field.subs(rad, simultaneous=True) * d.DEG - r_exp) == 0


def test_orbital_rate():
    assert cbers2.OMEGA0 == pytest.approx(1.0429e-3, rel=1e-4)
    assert 2 * np.pi / cbers2.OMEGA0 / 60 == pytest.approx(100.4, abs=0.05)
