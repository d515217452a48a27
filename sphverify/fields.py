"""Analytic test fields from scene-file text, e.g. ``u = "cos(3*x) + x**2"``.

The text is never evaluated: it is parsed with :mod:`ast` and only a small arithmetic
subset is translated, node by node, into sympy; derivatives are exact and compiled once.

Besides the smooth one-argument functions the language has ``abs(a)``, ``atan2(y, x)`` (the
angle of the point (x, y) in (-pi, pi]), ``min(a, b, ...)``, ``max(a, b, ...)`` and
``where(cond, a, b)`` (a where cond holds, else b; cond is one comparison ``<, <=, >, >=``,
allowed nowhere else). ``abs``, ``min``, ``max`` and ``where`` become sympy ``Piecewise``
expressions: their derivatives are exact away from the kinks (where two pieces meet, the
derivative is that of the piece whose condition holds, and a second derivative of a kink is not
the delta it is in the sense of distributions). ``atan2`` is smooth away from its cut, the ray
``x <= 0, y = 0``. The time ``t`` is a name only where a caller allows it (heat data).
"""

from __future__ import annotations

import ast
import functools
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy

ALLOWED_FUNCTIONS: tuple[str, ...] = (
    "sin", "cos", "tan", "exp", "log", "sqrt", "sinh", "cosh", "tanh",
    "abs", "atan2", "min", "max", "where")
MAX_LENGTH = 2000
_MAX_DEPTH = 100  # AST nesting; keeps recursion in parsing and sympy bounded
_MAX_EXPONENT = 1000  # |numeric exponent|; prevents runaway exact integer powers
_MAX_BITS = 100_000  # size of an exact rational power result
_DERIVATIVE = ("", " (its gradient)", " (its second derivatives)")
_COORDS = ("x", "y", "z")
_SYMBOLS = sympy.symbols(_COORDS)
_TIME = sympy.Symbol("t")


def _extremum(args: tuple[sympy.Expr, ...], wins) -> sympy.Expr:
    """max (wins = >=) or min (wins = <=) as a Piecewise: the first argument that wins against
    every later one."""
    pieces = [(a, sympy.And(*(wins(a, b) for b in args[i + 1:])))
              for i, a in enumerate(args[:-1])]
    return sympy.Piecewise(*pieces, (args[-1], True))


# name -> (least, most number of arguments, builder); "where" is built apart (its condition)
_FUNCTIONS: dict[str, tuple[int, float, Callable]] = {
    **{name: (1, 1, getattr(sympy, name)) for name in ALLOWED_FUNCTIONS[:9]},
    "abs": (1, 1, lambda a: sympy.Piecewise((a, a >= 0), (-a, True))),
    "atan2": (2, 2, sympy.atan2),
    "min": (2, float("inf"), lambda *a: _extremum(a, operator.le)),
    "max": (2, float("inf"), lambda *a: _extremum(a, operator.ge)),
    "where": (3, 3, None),
}
_COMPARE = {ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge}
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}
_KINDS = {ast.Attribute: "attribute access", ast.Subscript: "subscript", ast.Lambda: "lambda",
          ast.Compare: "comparison", ast.BoolOp: "boolean operator", ast.IfExp: "conditional",
          ast.BinOp: "operator", ast.UnaryOp: "operator"}


class FieldError(ValueError):
    """An analytic field is malformed or uses something that is not allowed."""


class NonFiniteError(FieldError):
    """A field (or anything sampled from it) is NaN, infinite or complex where it is sampled."""


def _point(x) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in np.atleast_1d(x)) + ")"


def require_finite(values: np.ndarray, points: np.ndarray, what: str) -> None:
    """Raise NonFiniteError naming ``what`` and the first point where ``values`` (one leading
    row per point of ``points``) is NaN, infinite or has an imaginary part."""
    v = np.asarray(values)
    bad = ~np.isfinite(v) | (np.iscomplexobj(v) and v.imag != 0)
    if not bad.any():
        return
    i = int(np.argwhere(bad)[0][0])
    value = v.reshape(len(v), -1)[i][bad.reshape(len(v), -1)[i]][0]
    raise NonFiniteError(f"{what} is {value} at x = {_point(points[i])}")


def _check_constants(expr: sympy.Expr, bad) -> None:
    """Every constant part of ``expr`` must be a finite real number in double precision:
    ``10**1000*x`` overflows, ``sqrt(-1)*x`` is complex — both refused before any sampling.
    Conditions (the comparisons of ``where``, a piecewise branch's True) are not numbers and are
    not checked; their sides are."""
    if not isinstance(expr, sympy.Expr):    # a condition, or a (value, condition) pair
        for arg in expr.args:
            _check_constants(arg, bad)
        return
    if expr.free_symbols:
        for arg in expr.args:
            _check_constants(arg, bad)
        return
    try:
        z = complex(sympy.N(expr))
    except (TypeError, ValueError, OverflowError):
        raise bad(f"constant {_short(str(expr))!r} is not a number") from None
    if not (np.isfinite(z.real) and np.isfinite(z.imag)):
        raise bad(f"constant {_short(str(expr))!r} overflows double precision")
    if abs(z.imag) > 1e-12 * max(1.0, abs(z.real)):
        raise bad(f"constant {_short(str(expr))!r} is complex ({z:.3g})")


def _check_dim(dim: int) -> None:
    if isinstance(dim, bool) or not isinstance(dim, int) or dim not in (1, 2, 3):
        raise FieldError(f"field dimension must be 1, 2 or 3, got {dim!r}")


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_expression(text: str, dim: int, time: bool = False) -> sympy.Expr:
    """Translate field text into a sympy expression without evaluating it.

    Parameters
    ----------
    text : str
        Expression in ``x``, ``y``, ``z`` (the first `dim` of them), ``pi``, int and
        float literals, ``+ - * / **``, unary ``-``/``+`` and calls of
        :data:`ALLOWED_FUNCTIONS` (see the module docstring for their arguments).
    dim : int
        Spatial dimension, 1, 2 or 3.
    time : bool
        Whether the time ``t`` is a name (heat data); else ``t`` is refused.

    Returns
    -------
    sympy.Expr
        The expression over the symbols ``x``, ``y``, ``z``.

    Raises
    ------
    FieldError
        With a one-line message naming the offending piece and what is allowed.
    """
    _check_dim(dim)
    if not isinstance(text, str):
        raise FieldError(f"field expression must be a string, got {type(text).__name__}")
    names = {str(s): s for s in _SYMBOLS[:dim]} | {"pi": sympy.pi}
    if time:
        names["t"] = _TIME

    def bad(reason: str) -> FieldError:
        return FieldError(
            f"field expression {_short(text)!r}: {reason} (allowed: {', '.join(names)};"
            f" functions: {', '.join(ALLOWED_FUNCTIONS)}; operators: + - * / **;"
            " comparisons < <= > >= only as the condition of where)"
        )

    def snippet(node: ast.AST) -> str:
        return _short(ast.unparse(node))

    def build(node: ast.AST, depth: int) -> sympy.Expr:
        if depth > _MAX_DEPTH:
            raise bad(f"expression nested deeper than {_MAX_DEPTH} levels")
        if isinstance(node, ast.Constant):
            if type(node.value) is int:
                return sympy.Integer(node.value)
            if type(node.value) is float:
                return sympy.Float(node.value)
            raise bad(f"literal {_short(repr(node.value))} not allowed (only int and float)")
        if isinstance(node, ast.Name):
            if node.id in names:
                return names[node.id]
            if node.id in _COORDS:
                raise bad(f"coordinate {node.id!r} not available in {dim}D")
            if node.id in _FUNCTIONS:
                raise bad(f"function {node.id!r} must be called")
            if node.id == "t":
                raise bad("unknown name 't' (the time t exists in heat data only)")
            raise bad(f"unknown name {_short(node.id)!r}")
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            left, right = build(node.left, depth + 1), build(node.right, depth + 1)
            if isinstance(node.op, ast.Pow) and right.is_Number and (
                abs(right) > _MAX_EXPONENT
                or left.is_Rational and right.is_Rational
                and max(left.p.bit_length(), left.q.bit_length()) * abs(right) > _MAX_BITS
            ):
                raise bad(f"power {snippet(node)!r} is too large")
            return _BINARY[type(node.op)](left, right)
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            return _UNARY[type(node.op)](build(node.operand, depth + 1))
        if isinstance(node, ast.Call):
            name = node.func.id if isinstance(node.func, ast.Name) else None
            if name not in _FUNCTIONS:
                raise bad(f"call of {snippet(node.func)!r} not allowed")
            if node.keywords:
                raise bad(f"keyword argument in {snippet(node)!r} not allowed")
            if any(isinstance(a, ast.Starred) for a in node.args):
                raise bad(f"starred argument in {snippet(node)!r} not allowed")
            least, most, builder = _FUNCTIONS[name]
            n = len(node.args)
            if not least <= n <= most:
                count = (f"exactly {'one argument' if least == 1 else f'{least} arguments'}"
                         if least == most else f"at least {least} arguments")
                raise bad(f"{name}() takes {count}, got {n} in {snippet(node)!r}")
            if name == "where":
                cond = condition(node.args[0], depth + 1)
                a, b = (build(arg, depth + 1) for arg in node.args[1:])
                return sympy.Piecewise((a, cond), (b, True))
            return builder(*(build(arg, depth + 1) for arg in node.args))
        if isinstance(node, ast.Compare):
            raise bad(f"comparison {snippet(node)!r} not allowed outside the condition of"
                      " where(cond, a, b)")
        kind = _KINDS.get(type(node), type(node).__name__)
        if isinstance(node, ast.BinOp | ast.UnaryOp):
            kind += f" {type(node.op).__name__}"
        raise bad(f"{kind} {snippet(node)!r} not allowed")

    def condition(node: ast.AST, depth: int):
        if not (isinstance(node, ast.Compare) and len(node.ops) == 1
                and type(node.ops[0]) in _COMPARE):
            raise bad(f"the condition of where must be one comparison a < b, a <= b, a > b or"
                      f" a >= b, got {snippet(node)!r}")
        left, right = build(node.left, depth + 1), build(node.comparators[0], depth + 1)
        return _COMPARE[type(node.ops[0])](left, right)

    if not text.strip():
        raise bad("empty expression")
    if len(text) > MAX_LENGTH:
        raise bad(f"{len(text)} characters long (limit {MAX_LENGTH})")
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError) as exc:
        raise bad(f"syntax error: {exc.msg if isinstance(exc, SyntaxError) else exc}") from None
    expr = build(tree.body, 0)
    if expr.has(sympy.zoo, sympy.oo, sympy.nan):
        raise bad("expression is undefined or infinite (e.g. division by zero)")
    _check_constants(expr, bad)
    return expr


def _compile(exprs: list[sympy.Expr], dim: int) -> Callable[[np.ndarray], np.ndarray]:
    """Lambdify `exprs` once; the result maps points (n, dim) to values (n, len(exprs))."""
    fn = sympy.lambdify(_SYMBOLS[:dim], exprs, modules="numpy")

    def evaluate(x: np.ndarray) -> np.ndarray:
        out = np.empty((x.shape[0], len(exprs)), dtype=np.float64)
        with np.errstate(all="ignore"):     # a NaN or inf is reported by the caller, once
            columns = fn(*x.T)
        for j, column in enumerate(columns):
            if np.iscomplexobj(column):
                raise NonFiniteError(f"field term {exprs[j]} evaluates to complex values")
            out[:, j] = column  # broadcasts constant terms to (n,)
        return out

    return evaluate


@dataclass(frozen=True)
class AnalyticField:
    """A scalar (one component) or vector (dim components) field with exact derivatives.

    Derivatives come from symbolic differentiation of the parsed expressions and are
    compiled to numpy once, at construction.  Build instances with :meth:`from_text`.

    Attributes
    ----------
    components : tuple of str
        The expression texts, one per component.
    dim : int
        Spatial dimension, 1, 2 or 3; points are arrays of shape ``(n, dim)``.
    vector : bool
        True when the field was given as a list (then it has `dim` components).
    t : float, optional
        The time at which expressions in ``t`` are taken (heat data); None: ``t`` is no name.
    """

    components: tuple[str, ...]
    dim: int
    vector: bool = False
    t: float | None = None
    _exprs: tuple[sympy.Expr, ...] = field(init=False, repr=False, compare=False)
    _compiled: tuple[Callable, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_dim(self.dim)
        if not isinstance(self.components, tuple):
            raise FieldError("components must be a tuple of strings; use AnalyticField.from_text")
        expected = self.dim if self.vector else 1
        if len(self.components) != expected:
            kind = "vector" if self.vector else "scalar"
            raise FieldError(f"a {kind} field in {self.dim}D needs {expected} component(s),"
                             f" got {len(self.components)}: {list(self.components)!r}")
        exprs = [parse_expression(text, self.dim, time=self.t is not None)
                 for text in self.components]
        if self.t is not None:
            exprs = [e.subs(_TIME, sympy.Float(self.t)) for e in exprs]
        syms = _SYMBOLS[: self.dim]
        try:
            grads = [sympy.diff(e, s) for e in exprs for s in syms]
            hessians = [sympy.diff(g, s) for g in grads for s in syms]
            compiled = tuple(_compile(es, self.dim) for es in (exprs, grads, hessians))
        except RecursionError:
            raise FieldError(f"field {list(self.components)!r} is nested too deeply to"
                             " differentiate") from None
        object.__setattr__(self, "_exprs", tuple(exprs))
        object.__setattr__(self, "_compiled", compiled)

    def __reduce__(self):
        return (type(self), (self.components, self.dim, self.vector, self.t))

    @classmethod
    def from_text(cls, u: str | Sequence[str], dim: int, t: float | None = None
                  ) -> AnalyticField:
        """Validate and build a field: a string is a scalar, a list of `dim` strings a vector;
        ``t``: the time of expressions in ``t`` (None: ``t`` is refused).

        Raises
        ------
        FieldError
            If an expression is not allowed or a vector has the wrong number of components.
        """
        if not isinstance(u, (str, Sequence)):
            raise FieldError(
                f"field must be a string or a list of strings, got {type(u).__name__}")
        vector = not isinstance(u, str)
        parts = tuple(u) if vector else (u,)
        if (all(isinstance(p, str) for p in parts) and isinstance(dim, int)
                and (t is None or isinstance(t, (int, float)))):
            return _built(cls, parts, dim, vector, t)
        return cls(parts, dim, vector=vector, t=t)     # refused by its own checks

    @property
    def is_vector(self) -> bool:
        """True when the field was given as a list of components."""
        return self.vector

    @property
    def n_components(self) -> int:
        """Number of components (1 for a scalar, `dim` for a vector)."""
        return len(self.components)

    def _evaluate(self, order: int, x: np.ndarray) -> np.ndarray:
        pts = np.asarray(x, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise ValueError(f"points must have shape (n, {self.dim}), got {pts.shape}")
        values = self._compiled[order](pts)
        values = values.reshape(len(pts), self.n_components, *(self.dim,) * order)
        for c, text in enumerate(self.components):
            require_finite(values[:, c], pts, f"field {_short(text)!r}{_DERIVATIVE[order]}")
        return values

    def value(self, x: np.ndarray) -> np.ndarray:
        """Field values, shape ``(n, n_components)``, at points `x` of shape ``(n, dim)``."""
        return self._evaluate(0, x)

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Gradient ``[i, c, k] = d u_c / d x_k`` at the points, shape ``(n, ncomp, dim)``."""
        return self._evaluate(1, x)

    def hessian(self, x: np.ndarray) -> np.ndarray:
        """Second derivatives ``[i, c, k, l]``, shape ``(n, ncomp, dim, dim)``."""
        return self._evaluate(2, x)

    def laplacian(self, x: np.ndarray) -> np.ndarray:
        """Laplacian of each component, shape ``(n, n_components)``."""
        return np.trace(self.hessian(x), axis1=2, axis2=3)

    def divergence(self, x: np.ndarray) -> np.ndarray:
        """Divergence of a vector field, shape ``(n,)``; FieldError for a scalar field."""
        self._require_vector()
        return np.trace(self.gradient(x), axis1=1, axis2=2)

    def normal_derivative(self, x: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """``grad u_c . normal`` at points and normals of shape ``(n, dim)`` -> ``(n, ncomp)``.

        The normal is used as given (not normalised).
        """
        return np.einsum("ick,ik->ic", self.gradient(x), np.asarray(normal, dtype=np.float64))

    def is_divergence_free(self) -> bool:
        """Symbolic check that ``simplify(div u) == 0``; FieldError for a scalar field."""
        self._require_vector()
        div = sum(sympy.diff(e, s) for e, s in zip(self._exprs, _SYMBOLS[: self.dim], strict=True))
        return sympy.simplify(div) == 0

    def _require_vector(self) -> None:
        if not self.vector:
            raise FieldError(f"divergence needs a vector field, got scalar {self.components[0]!r}")


@functools.lru_cache(maxsize=256)
def _built(cls, components: tuple, dim: int, vector: bool, t: float | None) -> AnalyticField:
    """An analytic field made once per process for its text: parsing, differentiating and
    compiling an expression takes 10-50 ms, and a run builds the same field many times (the
    scene's check, its finiteness probe and periodicity check, every task's fields, a FEM
    problem's data). The field is immutable, so the one object serves them all; an expression
    that fails is not kept (its FieldError is raised every time)."""
    return cls(components, dim, vector=vector, t=t)
