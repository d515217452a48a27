"""Treatments without sources outside the domain: the free-space control, plain truncation,
Shepard renormalisation (Shepard 1968: every row divided by gamma_i = sum_j V_j W_ij)."""

from . import Treatment, register_treatment

register_treatment(Treatment(
    "none", "free space (R^d): only on a fully periodic domain, the control where every operator "
    "shows its interior order", needs_walls=False))
register_treatment(Treatment(
    "truncation", "sum over the fluid particles only: the kernel support is cut at the wall"))
register_treatment(Treatment(
    "shepard", "truncation, every operator divided by gamma_i = sum_j V_j W_ij (Shepard 1968)",
    renormalise="discrete"))
