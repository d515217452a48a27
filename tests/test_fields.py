"""Tests for sphverify.fields: safe parsing and exact derivatives of analytic fields."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import sympy
from hypothesis import given, settings
from hypothesis import strategies as st

from sphverify.fields import ALLOWED_FUNCTIONS, AnalyticField, FieldError, parse_expression

TOL = {"rtol": 1e-12, "atol": 1e-12}


def points(dim: int, n: int = 25) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, dim))


def test_scalar_1d_value_gradient_laplacian():
    f = AnalyticField.from_text("cos(3*x) + x**2", 1)
    p = points(1)
    x = p[:, 0]
    np.testing.assert_allclose(f.value(p)[:, 0], np.cos(3 * x) + x**2, **TOL)
    np.testing.assert_allclose(f.gradient(p)[:, 0, 0], -3 * np.sin(3 * x) + 2 * x, **TOL)
    np.testing.assert_allclose(f.laplacian(p)[:, 0], -9 * np.cos(3 * x) + 2, **TOL)
    assert f.hessian(p).shape == (len(p), 1, 1, 1)
    assert not f.is_vector and f.n_components == 1


def test_scalar_2d_value_gradient_laplacian_hessian():
    f = AnalyticField.from_text("exp(x)*sin(y) + x*y**2", 2)
    p = points(2)
    x, y = p.T
    np.testing.assert_allclose(f.value(p)[:, 0], np.exp(x) * np.sin(y) + x * y**2, **TOL)
    grad = np.stack([np.exp(x) * np.sin(y) + y**2, np.exp(x) * np.cos(y) + 2 * x * y], axis=-1)
    np.testing.assert_allclose(f.gradient(p)[:, 0, :], grad, **TOL)
    np.testing.assert_allclose(f.laplacian(p)[:, 0], 2 * x, **TOL)
    np.testing.assert_allclose(f.hessian(p)[:, 0, 0, 1], np.exp(x) * np.cos(y) + 2 * y, **TOL)
    np.testing.assert_allclose(f.hessian(p)[:, 0, 1, 0], f.hessian(p)[:, 0, 0, 1], **TOL)


def test_scalar_3d_value_gradient_laplacian():
    f = AnalyticField.from_text("x*y*z + tanh(z)/2 + pi*x", 3)
    p = points(3)
    x, y, z = p.T
    sech2 = 1 - np.tanh(z) ** 2
    np.testing.assert_allclose(f.value(p)[:, 0], x * y * z + np.tanh(z) / 2 + np.pi * x, **TOL)
    grad = np.stack([y * z + np.pi, x * z, x * y + sech2 / 2], axis=-1)
    np.testing.assert_allclose(f.gradient(p)[:, 0, :], grad, **TOL)
    np.testing.assert_allclose(f.laplacian(p)[:, 0], -np.tanh(z) * sech2, **TOL)


def test_vector_2d_value_gradient_divergence_laplacian():
    f = AnalyticField.from_text(["sin(y)", "x*y"], 2)
    p = points(2)
    x, y = p.T
    assert f.is_vector and f.n_components == 2
    np.testing.assert_allclose(f.value(p), np.stack([np.sin(y), x * y], axis=-1), **TOL)
    grad = np.empty((len(p), 2, 2))
    grad[:, 0, 0], grad[:, 0, 1], grad[:, 1, 0], grad[:, 1, 1] = 0.0, np.cos(y), y, x
    np.testing.assert_allclose(f.gradient(p), grad, **TOL)
    np.testing.assert_allclose(f.divergence(p), x, **TOL)
    np.testing.assert_allclose(f.laplacian(p), np.stack([-np.sin(y), 0 * x], axis=-1), **TOL)


def test_vector_3d_divergence():
    f = AnalyticField.from_text(["x*y", "y*z", "log(1 + z**2)"], 3)
    p = points(3)
    x, y, z = p.T
    np.testing.assert_allclose(f.divergence(p), y + z + 2 * z / (1 + z**2), **TOL)


def test_normal_derivative_is_gradient_dot_normal():
    f = AnalyticField.from_text(["x**2*y", "sinh(y) - x"], 2)
    p = points(2)
    normal = np.random.default_rng(1).normal(size=p.shape)
    x, y = p.T
    expected = np.stack([2 * x * y * normal[:, 0] + x**2 * normal[:, 1],
                         -normal[:, 0] + np.cosh(y) * normal[:, 1]], axis=-1)
    np.testing.assert_allclose(f.normal_derivative(p, normal), expected, **TOL)


def test_is_divergence_free():
    assert AnalyticField.from_text(["sin(x)*cos(y)", "-cos(x)*sin(y)"], 2).is_divergence_free()
    assert not AnalyticField.from_text(["x", "y"], 2).is_divergence_free()


def test_divergence_of_scalar_field_raises():
    f = AnalyticField.from_text("x*y", 2)
    with pytest.raises(FieldError, match="vector field"):
        f.divergence(points(2))
    with pytest.raises(FieldError, match="vector field"):
        f.is_divergence_free()


def test_one_component_list_in_1d_is_a_vector():
    f = AnalyticField.from_text(["x**3"], 1)
    assert f.is_vector and f != AnalyticField.from_text("x**3", 1)
    np.testing.assert_allclose(f.divergence(points(1)), 3 * points(1)[:, 0] ** 2, **TOL)


@pytest.mark.parametrize("u", [["x"], ["x", "y", "z"]])
def test_vector_needs_dim_components(u):
    with pytest.raises(FieldError, match="needs 2 component"):
        AnalyticField.from_text(u, 2)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_constant_field_broadcasts(dim):
    f = AnalyticField.from_text("2.5", dim)
    p = points(dim, n=7)
    value, grad = f.value(p), f.gradient(p)
    assert value.shape == (7, 1) and value.dtype == np.float64
    np.testing.assert_array_equal(value, 2.5)
    assert grad.shape == (7, 1, dim) and grad.dtype == np.float64
    np.testing.assert_array_equal(grad, 0.0)
    assert f.laplacian(p).shape == (7, 1) and f.hessian(p).shape == (7, 1, dim, dim)


def test_linear_term_derivative_broadcasts():
    f = AnalyticField.from_text(["x", "3*y"], 2)
    np.testing.assert_array_equal(f.gradient(points(2, n=4)), np.tile([[1.0, 0.0], [0.0, 3.0]],
                                                                        (4, 1, 1)))


@pytest.mark.parametrize(
    ("text", "dim", "fragment"),
    [
        ("__import__('os')", 1, "call of '__import__'"),
        ("x.real", 1, "attribute access 'x.real'"),
        ("t", 1, "unknown name 't'"),
        ("y", 1, "coordinate 'y' not available in 1D"),
        ("sin(x, y)", 2, "exactly one argument, got 2"),
        ("x % 2", 1, "Mod 'x % 2'"),
        ("lambda: 1", 1, "lambda 'lambda: 1'"),
        ("", 1, "empty expression"),
        ("x +", 1, "syntax error"),
        ("1j", 1, "literal 1j"),
        ("a" * 3000, 1, "3000 characters"),
        ("sin(x=1)", 1, "keyword argument in 'sin(x=1)'"),
        ("True", 1, "literal True"),
        ("x // 2", 1, "FloorDiv"),
        ("x < 1", 1, "comparison"),
        ("1/0", 1, "division by zero"),
        ("2**10**9", 1, "too large"),
        ("-" * 150 + "x", 1, "nested deeper"),
    ],
)
def test_rejected_inputs(text, dim, fragment):
    with pytest.raises(FieldError) as info:
        parse_expression(text, dim)
    message = str(info.value)
    assert fragment in message
    assert "\n" not in message and "functions: " + ", ".join(ALLOWED_FUNCTIONS) in message
    assert isinstance(info.value, ValueError)


def test_rejected_component_of_vector_field():
    with pytest.raises(FieldError, match="coordinate 'z' not available in 2D"):
        AnalyticField.from_text(["x", "z"], 2)
    with pytest.raises(FieldError, match="unknown name 'open'"):
        AnalyticField.from_text(["x", "open"], 2)


def test_complex_values_are_an_error():
    with pytest.raises(FieldError, match="complex"):
        AnalyticField.from_text("log(-1) + x", 1).value(points(1))


def test_literals_are_exact_sympy_numbers():
    x = sympy.Symbol("x")
    assert parse_expression("2**-1 * x", 1) == sympy.Rational(1, 2) * x
    assert parse_expression("0.5 * x", 1) == sympy.Float(0.5) * x


@st.composite
def polynomial(draw, dim):
    """A random integer polynomial as (text, sympy expression built directly)."""
    names = ["x", "y", "z"][:dim]
    leaf = st.one_of(
        st.integers(-9, 9).map(lambda n: (f"({n})", sympy.Integer(n))),
        st.sampled_from(names).map(lambda s: (s, sympy.Symbol(s))),
    )

    def extend(children):
        binary = st.tuples(children, st.sampled_from("+-*"), children).map(
            lambda t: (f"({t[0][0]}) {t[1]} ({t[2][0]})",
                       {"+": sympy.Add, "-": lambda a, b: a - b, "*": sympy.Mul}[t[1]](
                           t[0][1], t[2][1])))
        power = st.tuples(children, st.integers(0, 3)).map(
            lambda t: (f"({t[0][0]})**{t[1]}", t[0][1] ** t[1]))
        return binary | power

    return draw(st.recursive(leaf, extend, max_leaves=8))


@settings(max_examples=60, deadline=None)
@given(data=st.data(), dim=st.integers(1, 3))
def test_laplacian_of_random_polynomials(data, dim):
    text, direct = data.draw(polynomial(dim))
    syms = sympy.symbols("x y z")[:dim]
    assert sympy.expand(parse_expression(text, dim) - direct) == 0
    laplacian = sum(sympy.diff(direct, s, 2) for s in syms)
    p = points(dim, n=10)
    expected = np.broadcast_to(sympy.lambdify(syms, laplacian, modules="numpy")(*p.T), (10,))
    f = AnalyticField.from_text(text, dim)
    np.testing.assert_allclose(f.laplacian(p)[:, 0], expected, rtol=1e-10, atol=1e-9)


def test_pickle_round_trip():
    f = AnalyticField.from_text(["sin(x)*y", "cos(x*y)"], 2)
    g = pickle.loads(pickle.dumps(f))
    p = points(2)
    assert g == f and hash(g) == hash(f) and g.is_vector
    np.testing.assert_array_equal(g.value(p), f.value(p))
    np.testing.assert_array_equal(g.laplacian(p), f.laplacian(p))


def test_a_field_is_built_once_per_text_and_a_refused_one_every_time():
    """Parsing, differentiating and compiling an expression is done once per process for its
    text (the scene's checks and every task build the same field); a refused expression raises
    its FieldError on every call, and input that cannot be a key gets the field's own error."""
    a = AnalyticField.from_text("exp(0.3*x)*cos(y)", 2)
    assert AnalyticField.from_text("exp(0.3*x)*cos(y)", 2) is a
    assert AnalyticField.from_text("exp(0.3*x)*cos(y)", 3) is not a
    assert AnalyticField.from_text(["x", "y"], 2).vector
    for _ in range(2):
        with pytest.raises(FieldError, match="not allowed"):
            AnalyticField.from_text("foo(x)", 2)
    with pytest.raises(FieldError, match="must be a string"):
        AnalyticField.from_text([["x"], "y"], 2)
    with pytest.raises(FieldError, match="dimension"):
        AnalyticField.from_text("x", [2])
