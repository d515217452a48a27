"""An assembled operator: a table of scalar entries over the blocks.

Each entry is a set of per-pair coefficients on every block plus a diagonal on the targets' own
values (the ``- u_i`` of the difference forms). Its value is  sum_b R_b u_b + S u_t  with u_b the
values on block b's sources: ``Assembled.apply`` evaluates it by the blocks' compiled mat-vecs,
``Assembled.matrices`` returns the very same coefficients as sparse R_b and S. Vector quantities
are stacked component-major: [all x-components, all y-components, ...].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .pairs import Block, dense

__all__ = ["Entry", "Assembled"]


@dataclass(frozen=True)
class Entry:
    """One scalar entry of an operator: sum_b sum_j coef[b]_ij u_b,j + diag_i u_i + const_i
    (``const``: terms that carry no unknown, e.g. pair-dependent ghost values; None for 0).
    A coefficient is an array over the block's pairs or a ``pairs.Product`` of two (not
    stored)."""

    coef: list[np.ndarray]
    diag: np.ndarray
    const: np.ndarray | None = None


@dataclass
class Assembled:
    """An operator on ``blocks``: the (n_out x n_in) table of scalar entries.

    ``apply`` gives its values; ``matrices`` the same operator as sparse matrices
    (R_b per block and S, component-major) for the stability analysis.
    """

    entries: list[list[Entry]]
    blocks: list[Block]

    @property
    def n_out(self) -> int:
        return len(self.entries)

    @property
    def n_in(self) -> int:
        return len(self.entries[0])

    def apply(self, sources: list[np.ndarray], own: np.ndarray) -> np.ndarray:
        """Values (n, n_out) from the source values of each block (n_src_b, n_in) and the
        targets' own values (n, n_in)."""
        out = np.zeros((len(own), self.n_out))
        for c in range(self.n_in):       # each output gets its terms in the order (c, diag, b)
            column = [row[c] for row in self.entries]
            for a, e in enumerate(column):
                out[:, a] += e.diag * own[:, c]
            for ib, (b, u) in enumerate(zip(self.blocks, sources)):
                values = b.matvecs([e.coef[ib] for e in column], np.ascontiguousarray(u[:, c]))
                for a, v in enumerate(values):
                    out[:, a] += v
        for a, row in enumerate(self.entries):
            for e in row:
                if e.const is not None:
                    out[:, a] += e.const
        return out

    def stored(self) -> "Assembled":
        """The same operator with its ``Product`` coefficients multiplied out, once: for a
        caller that reads every coefficient several times (a pass over a Product reads both its
        factors, over a stored coefficient one array). The same numbers."""
        return Assembled([[Entry([dense(c) for c in e.coef], e.diag, e.const) for e in row]
                          for row in self.entries], self.blocks)

    def constant(self) -> np.ndarray:
        """The terms without an unknown, stacked per output (component-major), (n_out n,)."""
        n = self.blocks[0].n_targets
        out = np.zeros((self.n_out, n))
        for a, row in enumerate(self.entries):
            for e in row:
                if e.const is not None:
                    out[a] += e.const
        return out.ravel()

    def bound(self, sources: list[np.ndarray], own: np.ndarray,
              memo: dict | None = None) -> np.ndarray:
        """sum over entries of sum_j |coef_ij| e_j + |diag_i| e_i: how far the operator can move
        when its input values carry errors of size e (per source, and per target) — (n,).
        ``memo``, a dict kept with this operator: a block's sums for errors equal to those of
        an earlier call are taken from it (treatments that share the operator and give a block
        the same values: the same numbers, added in the same order)."""
        out = np.zeros(len(own))
        for a, row in enumerate(self.entries):
            for c, e in enumerate(row):
                out += np.abs(e.diag) * own
                for ib, (b, coef, err) in enumerate(zip(self.blocks, e.coef, sources)):
                    err = np.ascontiguousarray(err)
                    seen = None if memo is None else memo.get((a, c, ib))
                    if seen is None or not np.array_equal(seen[0], err):
                        seen = (err, b.absmatvec(coef, err))
                        if memo is not None:
                            memo[(a, c, ib)] = seen
                    out += seen[1]
        return out

    def matrices(self) -> tuple[list[sp.csr_matrix], sp.csr_matrix]:
        """(R_b per block, S): sum_b R_b u_b + S u_t, vectors stacked component-major."""
        R = [sp.bmat([[b.matrix(e.coef[ib]) for e in row] for row in self.entries], format="csr")
             for ib, b in enumerate(self.blocks)]
        S = sp.bmat([[sp.diags(e.diag) for e in row] for row in self.entries], format="csr")
        return R, S
