"""Smoothing kernels W_h(r) = C_d h^-d w(r/h) and their radial derivatives.

Every kernel is a radial shape ``w(q)`` with support ``q <= radius_scale`` and normalisation
constants ``C_d`` chosen so that the integral of W_h over R^d is 1 (Dehnen & Aly 2012, MNRAS 425;
constants checked against PySPH ``pysph/base/kernels.py``; derivations in ``docs/theory.md``).
The built-in shapes are numba-compiled scalar functions of q: compiled loops call them through
``shape_pair(sid, q)`` (``sid`` the shape's index, ``compiled_shape``), and the array API
(``Kernel.w``, ``Kernel.dwdq``, ``value``, ``derivative``) runs them over arrays of q. Nothing is
compiled at import: each function is compiled (or loaded from numba's cache) on its first call.

A user kernel is one call::

    register_kernel(Kernel("my-kernel", 2.0, w, dwdq, norm={1: c1, 2: c2, 3: c3}))

where ``w`` and ``dwdq`` accept numpy arrays of q (such a kernel takes the numpy path of
``operators.make_block``; the compiled loops know only the built-in shapes).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Callable

import numba
import numpy as np

from . import plugins

__all__ = ["Kernel", "KERNELS", "register_kernel", "get_kernel", "CompiledShape",
           "compiled_shape", "shape_pair", "pair_weights"]

_scalar = numba.njit(cache=True)


@dataclass(frozen=True)
class Kernel:
    """A radial SPH kernel.

    Attributes
    ----------
    name : registry name used in scenes.
    radius_scale : support radius in units of h.
    w, dwdq : the shape w(q) and dw/dq, vectorised over arrays of q = r/h.
    norm : C_d per dimension d, so that W_h(r) = C_d h^-d w(r/h) integrates to 1.
    smoothness : number of continuous derivatives (beta of Quinlan et al. 2006); -1: the kernel
        itself jumps (at its cut).
    formula : the shape in plain text, for ``sphverify list``.
    w_1d, dwdq_1d : a different shape for 1-D, where the family has one (Wendland).
    """

    name: str
    radius_scale: float
    w: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    dwdq: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    norm: dict[int, float] = field(repr=False)
    smoothness: int = 2
    formula: str = ""
    w_1d: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)
    dwdq_1d: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        """A kernel that no sum could use is refused when it is made (ValueError, one line): a
        user's plugin kernel with a support of -1 h ran and failed every corrected row, one
        without a 1-D normalisation raised a KeyError deep in a task."""
        if not (isinstance(self.name, str) and self.name.strip()):
            raise ValueError(f"a kernel needs a name, got {self.name!r}")
        if not (isinstance(self.radius_scale, int | float) and math.isfinite(self.radius_scale)
                and self.radius_scale > 0):
            raise ValueError(f"kernel '{self.name}': radius_scale must be a positive number, "
                             f"got {self.radius_scale!r}")
        if not (isinstance(self.norm, dict) and self.norm and all(
                d in (1, 2, 3) and isinstance(c, int | float) and math.isfinite(c) and c > 0
                for d, c in self.norm.items())):
            raise ValueError(f"kernel '{self.name}': norm must map dimensions 1, 2, 3 to "
                             f"positive numbers C_d, got {self.norm!r}")

    def shape(self, dim: int) -> tuple[Callable, Callable]:
        """(w, dw/dq) for dimension ``dim``: Wendland kernels use the 1-D functions in 1-D."""
        if dim == 1 and self.w_1d is not None:
            return self.w_1d, self.dwdq_1d
        return self.w, self.dwdq

    def value(self, r: np.ndarray, h: float, dim: int) -> np.ndarray:
        """W_h(r) = C_d h^-d w(r/h)."""
        return self.norm[dim] / h**dim * self.shape(dim)[0](np.asarray(r, dtype=float) / h)

    def derivative(self, r: np.ndarray, h: float, dim: int) -> np.ndarray:
        """dW_h/dr = C_d h^-(d+1) w'(r/h)."""
        return self.norm[dim] / h ** (dim + 1) * self.shape(dim)[1](np.asarray(r, dtype=float) / h)

    def support(self, h: float) -> float:
        """Support radius radius_scale * h."""
        return self.radius_scale * h


KERNELS: dict[str, Kernel] = {}


def register_kernel(kernel: Kernel) -> Kernel:
    """Add ``kernel`` to the registry (replacing a user's entry of the same name: the package's
    own cannot be replaced) and return it; a registration from a user's module names that
    module as a plugin (``sphverify.plugins``)."""
    plugins.note(sys._getframe(1).f_globals.get("__name__"), "kernel", kernel.name)
    KERNELS[kernel.name] = kernel
    return kernel


def get_kernel(name: str) -> Kernel:
    """Look a kernel up by name; KeyError names the valid choices."""
    try:
        return KERNELS[name]
    except KeyError:
        raise KeyError(f"unknown kernel '{name}' (valid: {', '.join(sorted(KERNELS))})") from None


# --- M4 cubic B-spline (Monaghan & Lattanzio 1985), support 2h -------------------------------
@_scalar
def _cubic_w(q):
    if q < 1.0:
        return 0.25 * (2.0 - q) ** 3 - (1.0 - q) ** 3
    if q < 2.0:
        return 0.25 * (2.0 - q) ** 3
    return 0.0


@_scalar
def _cubic_dw(q):
    if q < 1.0:
        return -0.75 * (2.0 - q) ** 2 + 3.0 * (1.0 - q) ** 2
    if q < 2.0:
        return -0.75 * (2.0 - q) ** 2
    return 0.0


# --- M6 quintic B-spline, support 3h ----------------------------------------------------------
@_scalar
def _quintic_w(q):
    if q >= 3.0:
        return 0.0
    s = (3.0 - q) ** 5
    if q < 2.0:
        s -= 6.0 * (2.0 - q) ** 5
    if q < 1.0:
        s += 15.0 * (1.0 - q) ** 5
    return s


@_scalar
def _quintic_dw(q):
    if q >= 3.0:
        return 0.0
    s = -5.0 * (3.0 - q) ** 4
    if q < 2.0:
        s += 30.0 * (2.0 - q) ** 4
    if q < 1.0:
        s -= 75.0 * (1.0 - q) ** 4
    return s


# --- Wendland (1995) in the SPH convention H = 2h, q = r/h in [0, 2] ---------------------------
# 1-D uses the 1-D Wendland functions, 2-D/3-D the multi-D ones (Dehnen & Aly 2012, table 1).
@_scalar
def _wc2_1d_w(q):
    return (1.0 - 0.5 * q) ** 3 * (1.5 * q + 1.0) if q < 2.0 else 0.0


@_scalar
def _wc2_1d_dw(q):
    return -3.0 * q * (1.0 - 0.5 * q) ** 2 if q < 2.0 else 0.0


@_scalar
def _wc2_w(q):
    return (1.0 - 0.5 * q) ** 4 * (2.0 * q + 1.0) if q < 2.0 else 0.0


@_scalar
def _wc2_dw(q):
    return -5.0 * q * (1.0 - 0.5 * q) ** 3 if q < 2.0 else 0.0


@_scalar
def _wc4_1d_w(q):
    s = 0.5 * q
    return (1.0 - s) ** 5 * (1.0 + 5.0 * s + 8.0 * s * s) if q < 2.0 else 0.0


@_scalar
def _wc4_1d_dw(q):
    s = 0.5 * q
    return 0.5 * (-14.0 * s * (1.0 - s) ** 4 * (1.0 + 4.0 * s)) if q < 2.0 else 0.0


@_scalar
def _wc4_w(q):
    s = 0.5 * q
    return (1.0 - s) ** 6 * (1.0 + 6.0 * s + 35.0 / 3.0 * s * s) if q < 2.0 else 0.0


@_scalar
def _wc4_dw(q):
    s = 0.5 * q
    return 0.5 * (-56.0 / 3.0 * s * (1.0 - s) ** 5 * (1.0 + 5.0 * s)) if q < 2.0 else 0.0


@_scalar
def _wc6_1d_w(q):
    s = 0.5 * q
    return (1.0 - s) ** 7 * (1.0 + 7.0 * s + 19.0 * s * s + 21.0 * s**3) if q < 2.0 else 0.0


@_scalar
def _wc6_1d_dw(q):
    s = 0.5 * q
    return 0.5 * (-6.0 * s * (1.0 - s) ** 6 * (35.0 * s * s + 18.0 * s + 3.0)) if q < 2.0 else 0.0


@_scalar
def _wc6_w(q):
    s = 0.5 * q
    return (1.0 - s) ** 8 * (1.0 + 8.0 * s + 25.0 * s * s + 32.0 * s**3) if q < 2.0 else 0.0


@_scalar
def _wc6_dw(q):
    s = 0.5 * q
    return 0.5 * (-22.0 * s * (1.0 - s) ** 7 * (16.0 * s * s + 7.0 * s + 1.0)) if q < 2.0 else 0.0


# --- Gaussian, support 3h ----------------------------------------------------------------------
# ``gaussian``: exp(-q^2) - exp(-9) for q < 3, shifted so that it vanishes at its cut (continuous,
# with a kink there: smoothness 0) and renormalised. ``gaussian-truncated``: the plain exp(-q^2) cut
# at q = 3 and renormalised; it jumps by C e^-9 / h^d at the cut, so its analytic gradient misses a
# delta term: an O(1) floor of the gradient (docs/theory.md).
_E9 = math.exp(-9.0)


@_scalar
def _gauss_w(q):
    return math.exp(-q * q) - _E9 if q < 3.0 else 0.0


@_scalar
def _gauss_cut_w(q):
    return math.exp(-q * q) if q < 3.0 else 0.0


@_scalar
def _gauss_dw(q):
    return -2.0 * q * math.exp(-q * q) if q < 3.0 else 0.0


# --- the compiled dispatch ------------------------------------------------------------------
# Shape index -> (w, dw/dq). The index is what compiled loops take (``compiled_shape``); the
# if-chain is one predictable branch per call, and keeps every caller cacheable (numba cannot
# cache a function that takes another compiled function as an argument).
CUBIC, QUINTIC, GAUSS, GAUSS_CUT, WC2, WC2_1D, WC4, WC4_1D, WC6, WC6_1D = range(10)


@numba.njit(cache=True)
def shape_pair(sid, q):
    """(w(q), dw/dq(q)) of built-in shape ``sid`` (0 for an unknown index)."""
    if sid == WC2:
        return _wc2_w(q), _wc2_dw(q)
    if sid == WC2_1D:
        return _wc2_1d_w(q), _wc2_1d_dw(q)
    if sid == CUBIC:
        return _cubic_w(q), _cubic_dw(q)
    if sid == QUINTIC:
        return _quintic_w(q), _quintic_dw(q)
    if sid == GAUSS:
        return _gauss_w(q), _gauss_dw(q)
    if sid == GAUSS_CUT:
        return _gauss_cut_w(q), _gauss_dw(q)
    if sid == WC4:
        return _wc4_w(q), _wc4_dw(q)
    if sid == WC4_1D:
        return _wc4_1d_w(q), _wc4_1d_dw(q)
    if sid == WC6:
        return _wc6_w(q), _wc6_dw(q)
    if sid == WC6_1D:
        return _wc6_1d_w(q), _wc6_1d_dw(q)
    return 0.0, 0.0


@numba.njit(cache=True)
def pair_weights(sid, r, v, h):
    """(w, f) of one pair at distance r: w = v w(q), f = v w'(q) / (r h), q = r / h (f = 0 at
    r = 0). With v = V_j C_d h^-d these are V_j W_ij and V_j W'(r_ij) / r_ij."""
    wq, dwq = shape_pair(sid, r / h)
    return v * wq, (v * dwq / (r * h) if r > 0.0 else 0.0)


@numba.njit(cache=True)
def _evaluate(sid, deriv, q):
    out = np.empty(q.size)
    for i in range(q.size):
        out[i] = shape_pair(sid, q[i])[deriv]
    return out


@dataclass(frozen=True)
class CompiledShape:
    """Built-in shape ``sid``: w(q) (``deriv`` 0) or dw/dq (1) over an array (or a scalar) q."""

    sid: int
    deriv: int

    def __call__(self, q):
        q = np.asarray(q, dtype=float)
        out = _evaluate(self.sid, self.deriv, np.ascontiguousarray(q).ravel()).reshape(q.shape)
        return out if out.ndim else out[()]


def compiled_shape(kernel: Kernel, dim: int) -> int | None:
    """The shape index that compiled loops pass to ``shape_pair`` for ``kernel`` in ``dim``, or
    None for a kernel given as plain (numpy) functions."""
    w, dw = kernel.shape(dim)
    if isinstance(w, CompiledShape) and isinstance(dw, CompiledShape) and w.sid == dw.sid:
        return w.sid
    return None


def _pair(sid: int) -> tuple[CompiledShape, CompiledShape]:
    return CompiledShape(sid, 0), CompiledShape(sid, 1)


_PI = math.pi
register_kernel(Kernel(
    "cubic", 2.0, *_pair(CUBIC), {1: 2 / 3, 2: 10 / (7 * _PI), 3: 1 / _PI}, 2,
    "(2-q)^3/4 - (1-q)^3 [q<1]; (2-q)^3/4 [q<2]  (M4 B-spline)"))
register_kernel(Kernel(
    "quintic", 3.0, *_pair(QUINTIC), {1: 1 / 120, 2: 7 / (478 * _PI), 3: 1 / (120 * _PI)},
    4, "(3-q)^5 - 6(2-q)^5 + 15(1-q)^5 (pieces)  (M6 B-spline)"))
register_kernel(Kernel(
    "gaussian", 3.0, *_pair(GAUSS),
    {1: 1 / (math.sqrt(_PI) * math.erf(3.0) - 6 * _E9),
     2: 1 / (_PI * (1 - 10 * _E9)),
     3: 1 / (_PI**1.5 * math.erf(3.0) - 42 * _PI * _E9)},
    0, "exp(-q^2) - exp(-9), q<3, renormalised (vanishes at its cut, with a kink)"))
register_kernel(Kernel(
    "gaussian-truncated", 3.0, *_pair(GAUSS_CUT),
    {1: 1 / (math.sqrt(_PI) * math.erf(3.0)),
     2: 1 / (_PI * (1 - _E9)),
     3: 1 / (_PI**1.5 * (math.erf(3.0) - 6 * _E9 / math.sqrt(_PI)))},
    -1, "exp(-q^2), q<3, renormalised (jumps at 3h: an O(1) gradient floor 6 C e^-9 |u'| in 1-D)"))
register_kernel(Kernel(
    "wendland-c2", 2.0, *_pair(WC2), {1: 5 / 8, 2: 7 / (4 * _PI), 3: 21 / (16 * _PI)}, 2,
    "(1-q/2)^3 (1+3q/2) in 1-D; (1-q/2)^4 (1+2q) in 2-D/3-D", *_pair(WC2_1D)))
register_kernel(Kernel(
    "wendland-c4", 2.0, *_pair(WC4), {1: 3 / 4, 2: 9 / (4 * _PI), 3: 495 / (256 * _PI)}, 4,
    "(1-s)^5 (1+5s+8s^2) in 1-D; (1-s)^6 (1+6s+35s^2/3); s = q/2", *_pair(WC4_1D)))
register_kernel(Kernel(
    "wendland-c6", 2.0, *_pair(WC6), {1: 55 / 64, 2: 39 / (14 * _PI), 3: 1365 / (512 * _PI)},
    6, "(1-s)^7 (1+7s+19s^2+21s^3) in 1-D; (1-s)^8 (1+8s+25s^2+32s^3); s = q/2",
    *_pair(WC6_1D)))
