"""Boundary treatments: how the kernel support is closed at a wall.

A treatment is one module of its family, built from small shared parts (``boundary.context``):

* **sources** it sums over besides the fluid: ``"mirror"`` (the mirror images of the fluid
  across the walls: box faces, curved walls, polygon edges and corners), ``"layer"`` (a fixed
  layer of dummy particles outside the walls), ``"wall"`` (a boundary quadrature on the walls,
  for boundary-integral terms). Periodic images are always summed over (they are the domain
  itself);
* **values** on those sources (``Treatment.values``): affine maps of the fluid values
  (``boundary.values.ValueMap``), pair-dependent where the treatment needs it
  (``PairValues``: Takeda's ghost value depends on the target), so that M u + c stays exact;
* **row terms**: renormalisation of every row by the Shepard factor gamma_i, ``"discrete"``
  (sum_j V_j W_ij over the fluid: Shepard 1968) or ``"analytic"`` (int_Omega W_h(x_i - y) dy),
  as the kernel replacement W_ij -> W_ij / gamma_i (so a Bonet-Lok corrected operator is
  unchanged by it); and the boundary integrals, which the operator forms give the wall
  quadrature's nodes (``operators.Block.channel``, ``OperatorForm.wall_terms``).

Adding a treatment is one module with one ``register_treatment(Treatment(...))`` call; a
treatment registered in a user's module reaches process workers through ``sphverify.plugins``.
Treatments that close the support alike (``Treatment.closing``) share the assembled operators;
only their values differ.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Callable

from .. import domains, plugins
from ..operators import Block, Wall
from . import values as _values
from .conditions import Conditions
from .context import Context
from .mirror import extension

__all__ = ["Treatment", "TREATMENTS", "register_treatment", "get_treatment", "source_blocks",
           "value_maps", "closure", "extension", "refusal", "Context", "Conditions", "SOURCES"]

SOURCES = ("mirror", "layer", "wall")


@dataclass(frozen=True)
class Treatment:
    """A boundary treatment (see the module docstring).

    Attributes
    ----------
    name : registry name used in scenes.
    description : one line for ``sphverify list``: the formula and its source.
    sources : the source sets beyond the fluid, from SOURCES.
    values : ``values(ctx, part, field, conditions) -> ValueMap | None`` for the parts "images"
        (the mirror ghosts: use ``boundary.mirror.extension``) and "layer"; None leaves a part's
        default (periodic images copy their source; the ghosts of a treatment without
        "mirror" are masked out).
    renormalise : None, "discrete" or "analytic": every row divided by that gamma_i.
    needs_walls : False only for ``none``, the free-space control on a fully periodic domain.
    adjust_blocks : ``adjust_blocks(blocks, ctx) -> blocks``, a change to the shared blocks
        before renormalisation (USAW's per-pair wall distance); such a treatment shares its
        assembled operators with no other.
    """

    name: str
    description: str
    sources: tuple[str, ...] = ()
    values: Callable | None = None
    renormalise: str | None = None
    needs_walls: bool = True
    adjust_blocks: Callable | None = None

    def __post_init__(self):
        bad = [s for s in self.sources if s not in SOURCES]
        if bad:
            raise ValueError(f"treatment '{self.name}': unknown source(s) {bad} "
                             f"(valid: {', '.join(SOURCES)})")
        if self.renormalise not in (None, "discrete", "analytic"):
            raise ValueError(f"treatment '{self.name}': renormalise must be None, 'discrete' "
                             f"or 'analytic', not {self.renormalise!r}")

    @property
    def closing(self) -> tuple:
        """What the assembled operators depend on: treatments with the same closing share them."""
        return (tuple(sorted(self.sources)), self.renormalise,
                self.name if self.adjust_blocks else None)

    @property
    def ghosts(self) -> bool:
        """True when the treatment sums over sources outside the domain."""
        return "mirror" in self.sources or "layer" in self.sources

    @property
    def shepard(self) -> bool:
        """True when every row is divided by gamma_i."""
        return self.renormalise is not None


TREATMENTS: dict[str, Treatment] = {}


def register_treatment(t: Treatment) -> Treatment:
    """Add ``t`` to the registry (replacing a user's entry of the same name: the package's own
    cannot be replaced); a registration from a user's module names that module as a plugin
    (``sphverify.plugins``), so process workers load it."""
    plugins.note(sys._getframe(1).f_globals.get("__name__"), "treatment", t.name)
    TREATMENTS[t.name] = t
    return t


def get_treatment(name: str) -> Treatment:
    try:
        return TREATMENTS[name]
    except KeyError:
        raise KeyError(
            f"unknown treatment '{name}' (valid: {', '.join(sorted(TREATMENTS))})") from None


def refusal(t: Treatment, kind: str, dim: int, forms, continuous: bool,
            periodic=()) -> str | None:
    """Why ``t`` cannot run on a domain of ``kind`` in ``dim`` dimensions (``periodic``: its
    flags per axis, a box's) with the operator ``forms`` (and the continuous level,
    ``continuous``), or None."""
    box, known = kind in domains.BOX_KINDS, domains.get_domain(kind).known_walls
    if t.ghosts and not known:
        walled = ", ".join(k for k, d in domains.DOMAINS.items() if d.known_walls)
        return f"builds sources outside the walls: it needs a domain whose walls are known " \
               f"({walled}), not a {kind}"
    if t.ghosts and not box and dim == 3:
        return "needs mirror images or a dummy layer, which are built for boxes, and for 2-D " \
               "curved and polygonal walls only"
    if ("wall" in t.sources or t.renormalise == "analytic") and dim == 3 and not box:
        return "needs a boundary quadrature or the exact gamma, which are built in 1-D, 2-D " \
               "and on 3-D boxes only"
    if "wall" in t.sources and not known:
        return "needs a boundary quadrature, which needs walls that are flat faces, polygon " \
               "edges or circles"
    if t.renormalise:
        moot = [f"{f.operator}/{f.variant}" for f in forms if not f.renormalisable]
        if moot:
            return f"divides the kernel by gamma, which {', '.join(moot)} does not use"
    if t.renormalise == "analytic" and not known:
        return "needs the exact gamma, which needs walls that are flat faces, polygon edges " \
               "or circles"
    return None


def _fluid_side(ctx: Context) -> list[Block]:
    """The blocks of the fluid itself: the particles and their periodic copies (the images with
    the mirror ghosts masked out)."""
    out = [ctx.fluid]
    p = ctx.image_part()
    if p is not None:
        img, blk = p
        out.append(blk.scaled(source_mask=(~img.wall_mask()).astype(float)))
    return out


def _wall_blocks(ctx: Context, conditions: Conditions) -> list[Block]:
    """The boundary quadrature's two channels: the wall values and the wall fluxes."""
    nodes, blk = ctx.wall()
    dirichlet = (conditions.kinds(nodes.wall, vector=False) == "dirichlet").astype(float)
    info = Wall(nodes.normal, ctx.targets()[2], dirichlet)
    return [Block(blk.pairs, blk.dx, blk.w, blk.f, blk.y, channel, info, blk.volume)
            for channel in ("value", "flux")]


def source_blocks(t: Treatment, ctx: Context, conditions: Conditions | bool = False
                  ) -> list[Block]:
    """The blocks ``t`` sums over, in the order of ``value_maps``: the fluid, the images (the
    ghosts masked out unless ``t`` uses them), the dummy layer, the wall's value and flux nodes;
    every row divided by gamma_i when ``t`` renormalises."""
    conditions = Conditions.of(conditions)
    mirror = "mirror" in t.sources and ctx.has_images
    fluid = _fluid_side(ctx) if not mirror or t.renormalise == "discrete" else None
    blocks = [ctx.fluid, ctx.image_block] if mirror else list(fluid)
    if "layer" in t.sources:
        blocks.append(ctx.layer()[1])
    if "wall" in t.sources:
        blocks += _wall_blocks(ctx, conditions)
    if t.adjust_blocks is not None:
        blocks = t.adjust_blocks(blocks, ctx)
    if t.renormalise is None:
        return blocks
    gamma = (sum(b.rowsum(b.w) for b in fluid) if t.renormalise == "discrete"
             else ctx.gamma())
    return [b.scaled(row_factor=1.0 / gamma) for b in blocks]


def value_maps(t: Treatment, ctx: Context, field, conditions: Conditions | bool = False
               ) -> list[_values.ValueMap]:
    """The affine maps u_b = P_b u + a_b from the fluid values onto each block's sources."""
    conditions = Conditions.of(conditions)
    n, ncomp = len(ctx.y), field.n_components
    maps = [_values.copy(n, ncomp)]
    own = t.values or (lambda *args: None)
    if ctx.has_images:
        m = own(ctx, "images", field, conditions) if "mirror" in t.sources else None
        maps.append(m or extension(None, ctx.images, n, ctx.domain, field, conditions))
    if "layer" in t.sources:
        maps.append(own(ctx, "layer", field, conditions))
    if "wall" in t.sources:
        nodes = ctx.wall()[0]
        maps.append(_values.data(field.value(nodes.y), n))
        maps.append(_values.data(field.normal_derivative(nodes.y, nodes.normal), n))
    return maps


def closure(t: Treatment, ctx: Context, field, conditions: Conditions | bool = False):
    """(blocks, maps): the source blocks ``t`` sums over and the affine value maps onto them."""
    return source_blocks(t, ctx, conditions), value_maps(t, ctx, field, conditions)


from . import dummy, ghosts, integral, takeda, truncation  # noqa: E402,F401  (registration)
