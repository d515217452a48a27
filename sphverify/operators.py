"""SPH operators as sparse matrices over neighbour pairs.

Notation (DESIGN.md): x_ij = x_i - x_j, V_j the source volume, grad_i W_ij = W'(r) x_ij / r,
K_ij = -W'(r)/r >= 0. Every operator is assembled from *blocks*: one block per source particle set
(the fluid, its periodic images, its wall ghosts). A block carries, per pair, the volume-weighted
kernel ``w = V_j W_ij`` and ``f = V_j W'(r_ij)/r_ij`` (so V_j grad_i W_ij = f x_ij).

An operator is the pair (R_b per block, S): its value at the targets is

    sum_b R_b u_b + S u_t,

with u_b the values on block b's sources and u_t the targets' own values (the ``- u_i`` of the
difference forms). Composed with the map u_b = P_b u + a_b from the fluid unknowns to the source
values (see ``boundary``), this is the affine operator  M u + c,  M = sum_b R_b P_b + S,
c = sum_b R_b a_b — the same matrix the numbers come from and the stability analysis uses.
Vector quantities are stacked component-major: [all x-components, all y-components, ...].

Forms (Monaghan 2005, Rep. Prog. Phys. 68; Bonet & Lok 1999, CMAME 180; Morris, Fox & Zhu 1997,
JCP 136; Cleary & Monaghan 1999, JCP 148):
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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from .kernels import Kernel
from .neighbors import Pairs

__all__ = ["Block", "Assembled", "OperatorForm", "OPERATORS", "register_operator", "get_operator",
           "make_block", "assemble"]


@dataclass(frozen=True)
class Block:
    """Pair data between the targets and one source set."""

    pairs: Pairs
    dx: np.ndarray        # (npairs, d): x_i - y_j
    w: np.ndarray         # (npairs,): V_j W_ij
    f: np.ndarray         # (npairs,): V_j W'(r_ij) / r_ij   (0 for the self pair)
    y: np.ndarray         # (n_sources, d) source positions

    @property
    def n_targets(self) -> int:
        return len(self.pairs.indptr) - 1

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """The (n_targets, n_sources) CSR matrix with ``data`` on the pairs."""
        p = self.pairs
        return sp.csr_matrix((data, p.indices, p.indptr), shape=(self.n_targets, p.n_sources))

    def scaled(self, row_factor: np.ndarray | None = None,
               source_mask: np.ndarray | None = None) -> "Block":
        """Rows scaled by ``row_factor`` (Shepard) and/or pairs to masked-out sources zeroed."""
        s = np.ones(len(self.w))
        if row_factor is not None:
            s = s * row_factor[self.pairs.rows]
        if source_mask is not None:
            s = s * source_mask[self.pairs.indices]
        return Block(self.pairs, self.dx, self.w * s, self.f * s, self.y)


def make_block(x: np.ndarray, y: np.ndarray, volume: np.ndarray, pairs: Pairs, kernel: Kernel,
               h: float) -> Block:
    """Kernel values on the pairs between targets ``x`` and sources ``y`` with volumes ``volume``."""
    rows, cols = pairs.rows, pairs.indices
    dx = x[rows] - y[cols]
    r = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    dim = x.shape[1]
    v = volume[cols]
    w = v * kernel.value(r, h, dim)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(r > 0, v * kernel.derivative(r, h, dim) / np.where(r > 0, r, 1.0), 0.0)
    return Block(pairs, dx, w, f, y)


@dataclass
class Assembled:
    """sum_b R[b] u_b + S u_t for one operator (see the module docstring)."""

    R: list[sp.csr_matrix]
    S: sp.csr_matrix
    n_in: int       # components of the input field
    n_out: int      # components of the result


Part = tuple[list[sp.csr_matrix], sp.csr_matrix]   # (R_b per block, S) of one scalar entry


def _entry(blocks: list[Block], coef: Callable[[Block], np.ndarray], self_sign: float) -> Part:
    """sum_b sum_j coef_ij (u_j + self_sign u_i): block matrices and self_sign * diag(row sums)."""
    R = [b.matrix(coef(b)) for b in blocks]
    rowsum = sum(np.asarray(m.sum(axis=1)).ravel() for m in R)
    return R, sp.diags(self_sign * rowsum, format="csr")


def _stack(parts: list[list[Part]], nb: int) -> Assembled:
    """Assemble the (n_out x n_in) table of scalar entries into component-major matrices."""
    R = [sp.bmat([[e[0][ib] for e in row] for row in parts], format="csr") for ib in range(nb)]
    S = sp.bmat([[e[1] for e in row] for row in parts], format="csr")
    return Assembled(R, S, len(parts[0]), len(parts))


def _grad_entries(blocks: list[Block], dim: int, form: str, x_t: np.ndarray) -> list[Part]:
    """Component k of sum V_j (u_j + s u_i) grad_i W_ij, s by form; Bonet-Lok corrected if asked."""
    sign = {"standard": 0.0, "difference": -1.0, "symmetric": 1.0, "corrected": -1.0}[form]
    parts = [_entry(blocks, lambda b, k=k: b.f * b.dx[:, k], sign) for k in range(dim)]
    if form != "corrected":
        return parts
    L = _moment_inverse(blocks, dim, x_t)
    return [
        ([sum(sp.diags(L[:, a, k]) @ parts[k][0][ib] for k in range(dim))
          for ib in range(len(blocks))],
         sum(sp.diags(L[:, a, k]) @ parts[k][1] for k in range(dim)))
        for a in range(dim)
    ]


def _moment_inverse(blocks: list[Block], dim: int, x_t: np.ndarray) -> np.ndarray:
    """L_i = [sum V_j grad_i W_ij (x) (x_j - x_i)]^-1 over all blocks (Bonet & Lok 1999, eq. 45)."""
    M = np.zeros((blocks[0].n_targets, dim, dim))
    for b in blocks:
        for k in range(dim):
            g = b.matrix(b.f * b.dx[:, k])
            rowsum = np.asarray(g.sum(axis=1)).ravel()
            for m in range(dim):
                M[:, k, m] += g @ b.y[:, m] - rowsum * x_t[:, m]
    return np.linalg.inv(M)


def _interpolation(blocks, dim, x_t):
    return _stack([[_entry(blocks, lambda b: b.w, 0.0)]], len(blocks))


def _gradient(form):
    def build(blocks, dim, x_t):
        return _stack([[e] for e in _grad_entries(blocks, dim, form, x_t)], len(blocks))
    return build


def _divergence(form):
    def build(blocks, dim, x_t):
        return _stack([_grad_entries(blocks, dim, form, x_t)], len(blocks))
    return build


def _morris(blocks, dim, x_t):
    return _stack([[_entry(blocks, lambda b: -2.0 * b.f, -1.0)]], len(blocks))


def _cleary(blocks, dim, x_t):
    def coef(b, a, c):
        r2 = np.einsum("ij,ij->i", b.dx, b.dx)
        q = b.dx[:, a] * b.dx[:, c] / np.where(r2 > 0, r2, 1.0)
        return -2.0 * (dim + 2) * b.f * q
    return _stack([[_entry(blocks, lambda b, a=a, c=c: coef(b, a, c), -1.0) for c in range(dim)]
                   for a in range(dim)], len(blocks))


@dataclass(frozen=True)
class OperatorForm:
    """One operator variant: what it acts on, what it returns, and how it is built."""

    operator: str
    variant: str
    acts_on: str                   # "scalar" | "vector"
    build: Callable
    exact: Callable                # exact(field, x) -> (n, n_out)
    note: str = ""


OPERATORS: dict[tuple[str, str], OperatorForm] = {}


def register_operator(form: OperatorForm) -> OperatorForm:
    OPERATORS[(form.operator, form.variant)] = form
    return form


def get_operator(operator: str, variant: str) -> OperatorForm:
    try:
        return OPERATORS[(operator, variant)]
    except KeyError:
        valid = ", ".join(f"{o}/{v}" for o, v in sorted(OPERATORS))
        raise KeyError(f"unknown operator '{operator}/{variant}' (valid: {valid})") from None


def assemble(form: OperatorForm, blocks: list[Block], x_t: np.ndarray) -> Assembled:
    """Build ``form`` on ``blocks`` with target positions ``x_t``."""
    return form.build(blocks, x_t.shape[1], x_t)


def _exact_gradient(field, x):
    return field.gradient(x)[:, 0, :]


def _exact_divergence(field, x):
    return field.divergence(x)[:, None]


for _form in ("standard", "difference", "symmetric", "corrected"):
    register_operator(OperatorForm("gradient", _form, "scalar", _gradient(_form), _exact_gradient))
    register_operator(OperatorForm("divergence", _form, "vector", _divergence(_form),
                                   _exact_divergence))
register_operator(OperatorForm("interpolation", "plain", "scalar", _interpolation,
                               lambda field, x: field.value(x)))
register_operator(OperatorForm("laplacian", "morris", "scalar", _morris,
                               lambda field, x: field.laplacian(x)))
register_operator(OperatorForm("laplacian", "cleary", "vector", _cleary,
                               lambda field, x: field.laplacian(x),
                               "vector; equals lap u only for divergence-free fields "
                               "(its limit is lap u + 2 grad div u)"))
