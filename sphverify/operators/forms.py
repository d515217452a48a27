"""The operator forms: coefficient tables per neighbour pair, and the registry of variants.

Forms (Monaghan 2005, Rep. Prog. Phys. 68; Bonet & Lok 1999, CMAME 180; Morris, Fox & Zhu 1997,
JCP 136; Cleary & Monaghan 1999, JCP 148); notation of docs/theory.md §1.1 (x_ij = x_i - x_j,
V_j the source volume, grad_i W_ij = W'(r) x_ij / r, K_ij = -W'(r)/r >= 0):
  interpolation plain       sum V_j u_j W_ij
  gradient standard         sum V_j u_j grad_i W_ij
  gradient difference       sum V_j (u_j - u_i) grad_i W_ij
  gradient symmetric        sum V_j (u_j + u_i) grad_i W_ij
  gradient corrected        L_i sum V_j (u_j - u_i) grad_i W_ij,
                            L_i = [sum V_j grad_i W_ij (x) (x_j - x_i)]^-1   (Bonet-Lok)
  divergence (same forms)   with u_j grad_i W_ij -> u_j . grad_i W_ij
  laplacian morris          2 sum V_j (u_i - u_j) (x_ij . grad_i W_ij) / r_ij^2
  laplacian cleary          2 (d+2) sum V_j K_ij [(u_j - u_i) . x_ji] x_ji / r_ij^2
                            (vector; its continuum limit is lap u + 2 grad div u, so it equals
                            lap u only for divergence-free fields)
The other Laplacians are in ``operators.laplacians``, the MPS operators in ``operators.mps``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .. import plugins
from .assembled import Assembled, Entry
from .pairs import Block, Product

__all__ = ["OperatorForm", "OPERATORS", "register_operator", "get_operator", "assemble"]


def _entry(blocks: list[Block], coef: Callable[[Block], np.ndarray], self_sign: float) -> Entry:
    """sum_b sum_j coef_ij (u_j + self_sign u_i); wall flux nodes carry du/dn, not a value of u,
    so they take no self term."""
    cs = [coef(b) for b in blocks]
    if self_sign == 0.0:
        return Entry(cs, np.zeros(blocks[0].n_targets))
    return Entry(cs, self_sign * sum(b.rowsum(c) for b, c in zip(blocks, cs)
                                     if b.channel != "flux"))


def _combine(entries: list[Entry], weights: np.ndarray, blocks: list[Block]) -> Entry:
    """sum_k diag(weights[:, k]) entry_k: a row-wise linear combination of entries."""
    coef = [b.rowcombine(weights, [e.coef[ib] for e in entries]) for ib, b in enumerate(blocks)]
    return Entry(coef, sum(weights[:, k] * e.diag for k, e in enumerate(entries)))


def _zero(b: Block) -> np.ndarray:
    return np.zeros(b.pairs.n_pairs)


def _grad_kernel(b: Block, k: int) -> np.ndarray:
    """Component k of V_j grad_i W_ij on a volume block; on a wall's value nodes A_s W_is n_k,
    the boundary term of the integration by parts int_Omega u grad_x W + oint u W n dS
    = int_Omega grad u W (Macia et al. 2012, PTP 128:439, eq. 14); 0 on flux nodes. On a volume
    block the product f x_ij,k is not stored (``pairs.Product``)."""
    if b.channel == "volume":
        return Product.of(b.f, b.dx[:, k])
    if b.channel == "value":
        return b.w * b.wall.normal[b.pairs.indices, k]
    return _zero(b)


def _grad_entries(blocks: list[Block], dim: int, form: str, x_t: np.ndarray) -> list[Entry]:
    """Component k of sum V_j (u_j + s u_i) grad_i W_ij, s by form; Bonet-Lok corrected if asked."""
    sign = {"standard": 0.0, "difference": -1.0, "symmetric": 1.0, "corrected": -1.0}[form]
    parts = [_entry(blocks, lambda b, k=k: _grad_kernel(b, k), sign) for k in range(dim)]
    if form != "corrected":
        return parts
    L = _moment_inverse(blocks, dim)
    return [_combine(parts, L[:, a, :], blocks) for a in range(dim)]


def _moment_inverse(blocks: list[Block], dim: int) -> np.ndarray:
    """L_i = [sum V_j grad_i W_ij (x) (x_j - x_i)]^-1 over all blocks (Bonet & Lok 1999, eq. 45);
    a wall's value nodes add oint W n (x) (y - x_i) dS, so that with boundary integrals the
    moment is the integral of grad(y - x_i) W = gamma I and L = I/gamma."""
    M = np.zeros((blocks[0].n_targets, dim, dim))
    for b in blocks:
        if b.channel == "volume":     # (f xi_k) xi_m = (f dx_k) dx_m, bit for bit
            M -= b.moments(b.f, 2, full=True)
            continue
        for k in range(dim):
            for m in range(dim):
                M[:, k, m] -= b.rowsum(_grad_kernel(b, k) * b.dx[:, m])
    return np.linalg.inv(M)


def _interpolation(blocks, dim, x_t):
    return Assembled([[_entry(blocks, lambda b: b.w if not b.surface else _zero(b), 0.0)]],
                     blocks)


def _gradient(form):
    def build(blocks, dim, x_t):
        return Assembled([[e] for e in _grad_entries(blocks, dim, form, x_t)], blocks)
    return build


def _divergence(form):
    def build(blocks, dim, x_t):
        return Assembled([_grad_entries(blocks, dim, form, x_t)], blocks)
    return build


def _morris_kernel(b: Block) -> np.ndarray:
    """-2 V_j W'/r on a volume block. On the walls: with Dirichlet data the Takeda wall term
    (2/d_i) A_s W_is (u_w - u_i), the Takeda extension integrated in closed form over the region
    behind a flat wall (docs/theory.md §4.6; Takeda et al. 1994); with Neumann data the naive
    term 2 A_s W_is du/dn (docs/theory.md §4.6: it leaves an O(1) error). On a volume block -2 f
    is not stored (``pairs.Product``)."""
    if b.channel == "volume":
        return Product.of(b.f, -2.0)
    j = b.pairs.indices
    if b.channel == "value":
        if b.wall.pair_depth > 0:
            depth = np.maximum(np.abs(np.einsum("ij,ij->i", b.dx, b.wall.normal[j])),
                               b.wall.pair_depth)
        else:
            depth = b.wall.depth[b.pairs.rows]
        return 2.0 * b.w * b.wall.dirichlet[j] / depth
    return 2.0 * b.w * (1.0 - b.wall.dirichlet[j])


def _morris(blocks, dim, x_t):
    return Assembled([[_entry(blocks, _morris_kernel, -1.0)]], blocks)


def _cleary(blocks, dim, x_t):
    xx = {id(b): b.direction_tensor(-2.0 * (dim + 2)) for b in blocks}
    return Assembled([[_entry(blocks, lambda b, a=a, c=c: xx[id(b)][a, c], -1.0)
                       for c in range(dim)] for a in range(dim)], blocks)


@dataclass(frozen=True)
class OperatorForm:
    """One operator variant: what it acts on, what it returns, and how it is built.

    ``order`` is the operator's differential order (0 interpolation, 1 gradient and divergence,
    2 Laplacian): it sets the scale of relative errors (:meth:`scale`) and, with the
    smoothness of an extension, its predicted near-wall order.
    """

    operator: str
    variant: str
    acts_on: str                   # "scalar" | "vector"
    build: Callable
    exact: Callable                # exact(field, x) -> (n, n_out)
    note: str = ""
    order: int = 0
    quantity: str = "value"        # what a reference must supply: value | gradient | ...
    wall_terms: bool = False       # gives wall nodes boundary-integral terms (else: coefficient 0)
    params: tuple[str, ...] = ()   # keywords of ``build`` that ``assemble`` passes (e.g. MPS radii)
    renormalisable: bool = True    # built from the kernel (False: MPS weights; W/gamma is moot)
    by_family: bool = True         # included when a scene names the operator alone ("gradient")
    scratch: int | None = None     # per-pair arrays its build holds beside its entries (None:
                                   # the dimension d, a build that computes with stored tables)
    radial: bool = False           # its pair weight depends on r alone (interpolation, Morris):
                                   # a deviation odd along the wall cancels in it (smoothness)

    def scale(self, field, x: np.ndarray, exact: np.ndarray, length: float) -> float:
        """The size that relative errors divide by, taken from the field over the particles.

        The largest of max |exact value| and max |D^k u| (k = ``order``; the Frobenius norm of
        the k-th derivative tensor, where the field provides it); if both vanish (a Laplacian
        of a linear field, a gradient of a constant), the next lower derivative divided by the
        domain's ``length`` per missing order, max |D^j u| / length^(k - j). So a relative error
        does not change when the field is multiplied by a constant, and is never divided by an
        arbitrary 1. nan for a field that is zero at every particle.
        """
        sizes = [_largest(np.linalg.norm(exact.reshape(len(exact), -1), axis=1))]
        derivative = _derivative_sizes(field, x, self.order)
        sizes.append(derivative.get(self.order, 0.0))
        if max(sizes) > 0:
            return max(sizes)
        for j in range(self.order - 1, -1, -1):
            if derivative.get(j, 0.0) > 0:
                return derivative[j] / length ** (self.order - j)
        return float("nan")


def _largest(values: np.ndarray) -> float:
    return float(np.max(values)) if len(values) else 0.0


def _derivative_sizes(field, x: np.ndarray, up_to: int) -> dict[int, float]:
    """max over x of |D^j u| for j <= up_to, for the derivatives the field provides."""
    out = {0: _largest(np.linalg.norm(field.value(x), axis=1))}
    if up_to >= 1:
        out[1] = _largest(np.linalg.norm(field.gradient(x).reshape(len(x), -1), axis=1))
    if up_to >= 2 and hasattr(field, "hessian"):
        out[2] = _largest(np.linalg.norm(field.hessian(x).reshape(len(x), -1), axis=1))
    return out


OPERATORS: dict[tuple[str, str], OperatorForm] = {}


def register_operator(form: OperatorForm) -> OperatorForm:
    """Add ``form`` to the registry (replacing a user's form of the same operator and variant:
    the package's own cannot be replaced); a registration from a user's module names that
    module as a plugin (``sphverify.plugins``), so process workers load it."""
    plugins.note(sys._getframe(1).f_globals.get("__name__"), "operator",
                 f"{form.operator}/{form.variant}")   # before: a refusal replaces nothing
    OPERATORS[(form.operator, form.variant)] = form
    return form


def get_operator(operator: str, variant: str) -> OperatorForm:
    try:
        return OPERATORS[(operator, variant)]
    except KeyError:
        valid = ", ".join(f"{o}/{v}" for o, v in sorted(OPERATORS))
        raise KeyError(f"unknown operator '{operator}/{variant}' (valid: {valid})") from None


def assemble(form: OperatorForm, blocks: list[Block], x_t: np.ndarray, **params) -> Assembled:
    """Build ``form`` on ``blocks`` with target positions ``x_t``; ``params`` holds what some
    forms need beyond the pairs (``spacing``, the particle spacing; ``mps_re``, the MPS radii in
    units of it), of which each form gets the keys it names in ``OperatorForm.params``."""
    missing = [k for k in form.params if k not in params]
    if missing:
        raise ValueError(f"{form.operator}/{form.variant} needs {', '.join(missing)}")
    kw = {k: params[k] for k in form.params}
    if form.wall_terms or not any(b.surface for b in blocks):
        return form.build(blocks, x_t.shape[1], x_t, **kw)
    return _without_walls(form, blocks, x_t, kw)


def _without_walls(form: OperatorForm, blocks: list[Block], x_t: np.ndarray, kw: dict
                   ) -> Assembled:
    """A form without boundary-integral terms on blocks that include wall nodes: built on the
    volume blocks, the wall nodes given zero coefficients (the sum over the fluid alone)."""
    keep = [i for i, b in enumerate(blocks) if not b.surface]
    if "values" in kw:
        kw = kw | {"values": [kw["values"][i] for i in keep] + [kw["values"][-1]]}
    inner = form.build([blocks[i] for i in keep], x_t.shape[1], x_t, **kw)
    entries = []
    for row in inner.entries:
        out = []
        for e in row:
            coef = [np.zeros(b.pairs.n_pairs) for b in blocks]
            for i, c in zip(keep, e.coef):
                coef[i] = c
            out.append(Entry(coef, e.diag, e.const))
        entries.append(out)
    return Assembled(entries, blocks)


def _exact_gradient(field, x):
    return field.gradient(x)[:, 0, :]


def _exact_divergence(field, x):
    return field.divergence(x)[:, None]


for _form in ("standard", "difference", "symmetric", "corrected"):
    # built from products (pairs.Product) and tables they keep: no scratch arrays
    register_operator(OperatorForm("gradient", _form, "scalar", _gradient(_form), _exact_gradient,
                                   order=1, quantity="gradient", wall_terms=True, scratch=0))
    register_operator(OperatorForm("divergence", _form, "vector", _divergence(_form),
                                   _exact_divergence, order=1, quantity="divergence",
                                   wall_terms=True, scratch=0))
register_operator(OperatorForm("interpolation", "plain", "scalar", _interpolation,
                               lambda field, x: field.value(x), wall_terms=True, scratch=0,
                               radial=True))
register_operator(OperatorForm("laplacian", "morris", "scalar", _morris,
                               lambda field, x: field.laplacian(x), order=2, quantity="laplacian",
                               wall_terms=True, scratch=0, radial=True))
register_operator(OperatorForm("laplacian", "cleary", "vector", _cleary,
                               lambda field, x: field.laplacian(x),
                               "equals lap u only for divergence-free fields "
                               "(its limit is lap u + 2 grad div u)", order=2,
                               quantity="laplacian", scratch=0))
