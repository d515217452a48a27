"""Scene texts shared by the command-line tests: ``TINY``, a 1-D scene that runs in a second
(interpolation and the corrected gradient, truncation and Shepard, three levels), and
``HOLDS``, an expectation that its results meet."""

TINY = """
name = "tiny"
dim = 1
[domain]
kind = "interval"
bounds = [0.0, 1.0]
[field]
kind = "analytic"
u = "exp(0.9*x) + sin(2*x + 0.3)"
[discretization]
kernels = ["wendland-c2"]
h = [0.08, 0.04, 0.02]
h_over_eps = 4.0
[study]
operators = ["interpolation", "gradient/corrected"]
treatments = ["truncation", "shepard"]
"""

HOLDS = """[[expect]]
scene = "tiny"
operator = "interpolation"
treatment = "truncation"
region = "band"
norm = "linf"
verdict = "inconsistent"
source = "(1 - gamma) u = O(1)"
"""
