"""Boundary integrals: renormalisation by gamma plus the boundary term of the integration by
parts (Macia, Gonzalez, Cercos-Pita & Souto-Iglesias 2012, PTP 128:439; Kulasegaram et al. 2004,
Comput. Mech. 33:316; Ferrand et al. 2013, IJNMF 71:446).

The operator sums over the fluid and over a boundary quadrature of the walls
(``boundary.walls``), and every row is divided by gamma_i:

  gradient     (1/gamma) [ sum_j V_j u_j grad_i W_ij + oint u_w W n dS ]
               = (1/gamma) int_Omega grad u W  at the continuous level: O(h) at the wall
  divergence   the same with u_j . grad_i W_ij and u_w . n
  Laplacian    Morris plus, on walls with Dirichlet data, the Takeda wall term
               -(2/d_i) oint (u_i - u_w) W dS (the Takeda extension integrated in closed form
               behind a flat wall, d_i the target's wall distance: O(h) once divided by gamma);
               on walls with Neumann data the naive term 2 oint du/dn W dS (O(1))
  interpolation  the Shepard interpolation

(docs/theory.md §4.6; the forms' own terms are in ``operators``: ``_grad_kernel``,
``_morris_kernel``). A form that defines no boundary term (``OperatorForm.wall_terms`` False:
the Cleary, Espanol-Revenga, Schwaiger and Fatehi-Manzari Laplacians) is the renormalised sum
over the fluid alone under these treatments. The wall data are the field's exact trace u_w and
flux du/dn at the nodes. The difference, symmetric and corrected forms take the wall term with
their own u_i term (the corrected form's moment includes oint W n (x) (y - x_i) dS, which makes
it exact for linear fields with the wall term).

  boundary-integral           gamma = sum_j V_j W_ij over the fluid (discrete): the discrete
                              volume sum against an exact boundary term, the two-scale trap of
                              docs/theory.md §5.1 (divergent at a fixed h/eps)
  boundary-integral-analytic  gamma = int_Omega W_h(x_i - y) dy, exact (``walls.exact_gamma``)
  usaw                        the unified semi-analytical wall (Kulasegaram 2004, Ferrand 2013):
                              gamma exact from the wall geometry, the wall term per segment
                              (grad gamma_as = int_s W n dS), and the Laplacian's wall-shear
                              term divided by each pair's normal distance max(|x_is . n|, eps/1000)
                              (equal to d_i on a flat wall); its gradient in Ferrand's form is
                              ``gradient/symmetric`` under it: sum (p_a + p_b) ... + sum_s
                              (p_a + p_s) grad gamma_as
"""

from __future__ import annotations

from dataclasses import replace

from . import Treatment, register_treatment

register_treatment(Treatment(
    "boundary-integral", "Macia et al. 2012: rows divided by the discrete gamma plus the "
    "boundary term (gradient, divergence; Takeda wall term or naive Neumann term in Morris)",
    sources=("wall",), renormalise="discrete"))
register_treatment(Treatment(
    "boundary-integral-analytic", "the boundary-integral treatment with the exact gamma = "
    "int_Omega W_h(x - y) dy", sources=("wall",), renormalise="analytic"))


def _usaw_walls(blocks, ctx):
    """The wall blocks with each pair's own normal distance in the Laplacian's wall term."""
    return [replace(b, wall=replace(b.wall, pair_depth=1e-3 * ctx.eps)) if b.surface else b
            for b in blocks]


register_treatment(Treatment(
    "usaw", "Kulasegaram 2004 / Ferrand 2013: exact gamma from the wall segments, "
    "grad gamma_as wall terms, wall shear over each pair's normal distance", sources=("wall",),
    renormalise="analytic", adjust_blocks=_usaw_walls))
