"""SPH operators over neighbour pairs.

Every operator is assembled from *blocks*: one block per source particle set (the fluid, its
periodic images, its wall ghosts, a dummy layer, a wall quadrature), each with its pairs and their
kernel values (``pairs``). An operator is a table of scalar entries, each a set of per-pair
coefficients on every block plus a diagonal on the targets' own values (``assembled``), built by an
operator form (``forms``: interpolation, gradient, divergence, the Morris and Cleary Laplacians;
``laplacians``: Espanol-Revenga, Schwaiger, Fatehi-Manzari; ``mps``: the MPS operators). Its value
is

    sum_b R_b u_b + S u_t,

with u_b the values on block b's sources. ``Assembled.apply`` evaluates it by compiled mat-vecs;
``Assembled.matrices`` returns the very same coefficients as sparse R_b and S. Composed with the
map u_b = P_b u + a_b from the fluid unknowns to the source values (see ``boundary``), it is the
affine operator  M u + c,  M = sum_b R_b P_b + S,  c = sum_b R_b a_b -- the matrix the stability
analysis uses, built from the same numbers.

A new variant is one ``OperatorForm`` and one ``register_operator`` (in a module of this package,
or a plugin's).
"""

from . import laplacians, mps  # noqa: F401  (their forms register at import)
from .assembled import Assembled, Entry
from .forms import OPERATORS, OperatorForm, assemble, get_operator, register_operator
from .pairs import Block, Wall, block, make_block, warm_up

__all__ = ["Block", "Wall", "Entry", "Assembled", "OperatorForm", "OPERATORS",
           "register_operator", "get_operator", "block", "make_block", "assemble", "warm_up"]
