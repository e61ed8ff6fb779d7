"""Parameter sets, presets and friction laws: validation and the paper's values."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import squeal as s

BASIC = s.preset("paper-cea")["params"]


@pytest.mark.parametrize(
    "field,value,allowed",
    [
        ("m_p", 0.0, ">= 1e-6 and <= 1e+06 (kg)"),
        ("m_d", 1e-300, ">= 1e-6"),
        ("k2", -1e7, "> 0"),
        ("c1", -0.1, ">= 0"),
        ("l0", 0.0, "> 0"),
        ("e", float("nan"), "finite"),
        ("I", float("inf"), ">= 1e-12 and <= 1e+06 (kg m^2)"),
        ("I", 1e-13, ">= 1e-12"),
        ("v0", -2.0, "> 0"),
        # beyond any brake: these overflow the model's arithmetic (k2 / m_p is inf)
        ("k2", 1e308, "<= 1e+15 (N/m)"),
        ("k_r", 1e16, "<= 1e+15 (N m/rad)"),
        ("c2", 1e300, "<= 1e+12 (N s/m)"),
        ("m_p", 1e10, "<= 1e+06 (kg)"),
        ("e", -20.0, ">= -10 and <= 10 (m)"),
        ("v0", 1e5, "<= 1000 (m/s)"),
    ],
)
def test_bad_values_name_field_value_and_range(field, value, allowed):
    with pytest.raises(s.ParameterError) as e:
        BASIC.replace(**{field: value})
    assert e.value.field == field
    msg = str(e.value)
    assert msg.startswith(f"{field} = ") and allowed in msg


def test_bad_value_in_a_batch_is_reported():
    with pytest.raises(s.ParameterError, match=r"k_c = -5\.0"):
        BASIC.replace(k_c=np.array([1e8, -5.0, 1e7]))


def test_unknown_field_and_non_numbers():
    with pytest.raises(KeyError, match="k4"):
        BASIC.replace(k4=1.0)
    with pytest.raises(s.ParameterError):
        BASIC.replace(k1="big")


def test_friction_laws():
    with pytest.raises(s.ParameterError, match="mu_s"):
        s.Stribeck(0.3, 0.6, 0.1)
    with pytest.raises(s.ParameterError, match="mu"):
        s.Coulomb(-0.1)
    law = s.Stribeck(0.6, 0.3, 0.1)
    v = np.array([0.0, 1.0, 10.0])
    np.testing.assert_allclose(law.mu_of(v), 0.3 + 0.3 * np.exp(-0.1 * v))
    # slope by central differences
    h = 1e-6
    np.testing.assert_allclose(law.slope(v[1:]), (law.mu_of(v[1:] + h) - law.mu_of(v[1:] - h)) / (2 * h), rtol=1e-6)
    assert law.mu_static == 0.6 and s.Coulomb(0.4).mu_static == 0.4
    assert s.make_law("coulomb", mu=0.3) == s.Coulomb(0.3)
    with pytest.raises(KeyError, match="mu_k"):
        s.make_law("stribeck", mu_s=0.6, gamma=0.1)


def test_presets_hold_the_papers_values():
    p = s.preset("paper-cea")["params"]
    assert (p.m_p, p.I, p.m_d, p.h, p.e) == (0.4, 5.1e-4, 0.5, 0.03, -0.006)
    assert p.k1 == p.k3 == p.k_c == 1e8 and p.k2 == 1e7 and p.k_r == 3e5
    assert p.c1 == p.c2 == p.c3 == p.c_r == p.c_c == 0
    f7 = s.preset("paper-fig7")["params"]
    assert (f7.h, f7.e, f7.k1, f7.k_c, f7.k2, f7.k3, f7.k_r, f7.I) == (0.015, -0.016, 1e7, 1e7, 1e8, 2e8, 2e5, 5e-4)
    f8 = s.preset("paper-fig8")["params"]
    assert f8.k_c == 5e7 and f8.k1 == f8.k3 == 0.2 * 5e7 and f8.k2 == 2 * 5e7
    f11 = s.preset("paper-fig11")["params"]
    assert f11.k2 == pytest.approx(0.6 * 5e7) and f11.k3 == pytest.approx(2.2 * 5e7)
    with pytest.raises(KeyError, match="paper-cea"):
        s.preset("paper-fig99")


@settings(max_examples=40, deadline=None)
@given(
    k2=st.floats(1e6, 1e9),
    k3=st.floats(1e6, 1e9),
    kc=st.floats(1e6, 1e9),
    e=st.floats(-0.02, 0.02),
    mu=st.floats(0.0, 0.9),
    off=st.floats(-3.0, 3.0),
    reg=st.sampled_from(["tanh", "switch"]),
)
def test_property_transients_end_ok_or_with_a_named_failure(k2, k3, kc, e, mu, off, reg):
    p = s.preset("paper-fig8")["params"].replace(k2=k2, k3=k3, k_c=kc, e=e)
    law = s.Coulomb(mu)
    d_eq = float(s.linearise(p, law).F_c / kc)
    r = s.simulate(
        p,
        law,
        s.SolverOptions(t_end=2e-3, output_rate=20000, regularization=reg, max_steps=200_000),
        initial={"x2": off * d_eq},
    )
    assert np.all(np.isfinite(r.y)) and np.all(np.isfinite(r.derived))
    if r.ok:
        assert len(r.t) == 41
        # contact force never pulls, and vanishes when separated
        assert np.all(r["F_c"] >= 0) and np.all(r["F_c"][r.contact == 0] == 0)
        assert np.all(np.abs(r["F_f"]) <= max(law.mu_static, 1e-300) * r["F_c"] * (1 + 1e-9) + 1e-9)
    else:
        # stopped before t_end, for the reason its status names
        assert len(r.t) < 41 and r.message
        assert {
            "max_steps": lambda: r.steps + r.rejected == 200_000,
            "diverged": lambda: "physical range" in r.message,
            "step_underflow": lambda: "resolution of t" in r.message,
            "too_many_events": lambda: len(r.events.t) == r.options.max_events,
        }[r.status]()
