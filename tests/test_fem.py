"""Finite-element references: convergence rates, error estimate, boundary data, Stokes, heat,
mesh files and the cache."""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import meshio
import numpy as np
import pytest
from skfem import Functional, MeshTri1

from sphverify.fields import AnalyticField
from sphverify.references import fem, refcache
from sphverify.references.fem import FEMError, ReferenceProblem

SQUARE = {"kind": "rectangle", "bounds": [[0, 1], [0, 1]]}
DISC = {"kind": "disc", "center": [0.0, 0.0], "radius": 1.0}
RNG = np.random.default_rng(7)


def l2_errors(level: dict, exact: AnalyticField) -> tuple[float, float]:
    """L2 norms of u_h - u and grad(u_h - u) by the basis' quadrature."""
    d = level["u"]
    basis, dim = d.basis, d.basis.mesh.dim()

    def exact_at(w, which):
        x = np.asarray(w.x).reshape(dim, -1).T
        return getattr(exact, which)(x)

    def e_value(w):
        return (w.u - exact_at(w, "value")[:, 0].reshape(w.u.shape)) ** 2

    def e_grad(w):
        g = exact_at(w, "gradient")[:, 0, :].T.reshape(w.u.grad.shape)
        return ((w.u.grad - g) ** 2).sum(axis=0)

    uh = basis.interpolate(d.dofs[0])
    return tuple(float(np.sqrt(Functional(e).assemble(basis, u=uh))) for e in (e_value, e_grad))


def rates(domain: dict, exact: str, sizes: list[float], degree: int = 2,
          dirichlet: str | None = None) -> np.ndarray:
    """Fitted orders (value, gradient) of the L2 errors over the meshes."""
    problem = ReferenceProblem("poisson", domain, exact=exact, dirichlet=dirichlet)
    h, err = [], []
    for size in sizes:
        mesh = fem.build_mesh(domain, size)
        field = AnalyticField.from_text(exact, mesh.dim())
        h.append(mesh.param())
        err.append(l2_errors(fem.solve_discrete(problem, mesh, degree), field))
    return np.array([np.polyfit(np.log(h), np.log(e), 1)[0] for e in np.array(err).T])


def disc_points(n: int, r_max: float = 1.0) -> np.ndarray:
    r, th = r_max * np.sqrt(RNG.random(n)), 2 * np.pi * RNG.random(n)
    return np.c_[r * np.cos(th), r * np.sin(th)]


# --- convergence -------------------------------------------------------------------------------

def test_p2_rates_square():
    np.testing.assert_allclose(rates(SQUARE, "sin(pi*x)*sin(pi*y)", [1 / 4, 1 / 8, 1 / 16]),
                               [3, 2], atol=0.1)


def test_p2_rates_box():
    box = {"kind": "box", "bounds": [[0, 1], [0, 1], [0, 1]]}
    np.testing.assert_allclose(rates(box, "exp(x)*sin(y)*cos(z)", [1 / 2, 1 / 4, 1 / 8]),
                               [3, 2], atol=0.1)


def test_p2_rates_curved_disc_are_not_capped_by_the_geometry():
    """u = 0 is imposed at the wall nodes: on a polygon that misplaces the wall by O(h^2)."""
    value, gradient = rates(DISC, "cos(pi*(x**2+y**2)/2)", [0.4, 0.2, 0.1], dirichlet="0")
    assert abs(value - 3) < 0.1 and abs(gradient - 2) < 0.1


# --- the reference and its error estimate ------------------------------------------------------

SINGULAR = "(x**2 + y**2)**(1/3) * sin(2/3*(3*pi/4 + atan2(-(x + y), y - x)))"  # L-shape corner
SMOOTH = "exp(0.5*x + 0.3*y)*cos(2*x*y)"
SMOOTH_DY = "0.3*exp(0.5*x + 0.3*y)*cos(2*x*y) - 2*x*exp(0.5*x + 0.3*y)*sin(2*x*y)"
PSI_CURL = ["2*x**2*(1 - x)**2*y*(1 - y)*(1 - 2*y)", "-2*x*(1 - x)*(1 - 2*x)*y**2*(1 - y)**2"]
BOX = {"kind": "box", "bounds": [[0, 1], [0, 1], [0, 1]]}
VALIDATION = {  # problems with an exact solution, small enough for a test: degree, mesh size
    "square P2": dict(kind="poisson", domain=SQUARE, exact=SMOOTH, degree=2, mesh_size=1 / 32),
    "square P3": dict(kind="poisson", domain=SQUARE, exact=SMOOTH, degree=3, mesh_size=1 / 16),
    "square mixed P2": dict(kind="poisson", domain=SQUARE, exact=SMOOTH, degree=2,
                            mesh_size=1 / 32, dirichlet={"left": SMOOTH, "right": SMOOTH},
                            neumann={"top": SMOOTH_DY, "bottom": f"-({SMOOTH_DY})"}),
    "disc P2": dict(kind="poisson", domain=DISC, exact="cos(pi*(x**2+y**2)/2)", dirichlet="0",
                    degree=2, mesh_size=0.1),
    "disc P4": dict(kind="poisson", domain=DISC, exact="exp(x)*sin(y)", degree=4,
                    mesh_size=0.2),
    "L-shape singular P2": dict(kind="poisson", domain={"kind": "lshape"}, exact=SINGULAR,
                                degree=2, mesh_size=1 / 32),
    "L-shape singular P3": dict(kind="poisson", domain={"kind": "lshape"}, exact=SINGULAR,
                                degree=3, mesh_size=1 / 16),
    "box P2 (poisson-box3d)": dict(kind="poisson", domain=BOX,
                                   exact="exp(0.5*x + 0.3*y) * cos(0.7*z)", degree=2,
                                   mesh_size=1 / 8),
    "Stokes P2 (stokes-manufactured)": dict(kind="stokes", domain=SQUARE,
                                            exact_velocity=PSI_CURL,
                                            exact_pressure="sin(pi*x)*cos(pi*y)", degree=2,
                                            mesh_size=1 / 32),
    "Stokes P3 (stokes-manufactured)": dict(kind="stokes", domain=SQUARE,
                                            exact_velocity=PSI_CURL,
                                            exact_pressure="sin(pi*x)*cos(pi*y)", degree=3,
                                            mesh_size=1 / 16),
    "heat P2": dict(kind="heat", domain=SQUARE, time=0.1, degree=2, mesh_size=1 / 16,
                    exact="exp(-2*pi**2*t)*sin(pi*x)*sin(pi*y) + x*y*t"),
    "heat P3": dict(kind="heat", domain=SQUARE, time=0.5, degree=3, mesh_size=1 / 8,
                    exact="exp(-t)*cos(x + 2*y)"),
}


@pytest.mark.parametrize("name", VALIDATION)
def test_ref_err_is_between_one_and_ten_times_the_true_error(name):
    """Issue 6: ref_err estimates the error of the reported solution, not of a coarser one:
    estimated / true max error over the sample points in [1, 10] for every quantity (value,
    gradient; Stokes: velocity Laplacian, pressure value and gradient; heat: u_t - f)."""
    field = fem.solve_reference(ReferenceProblem(**VALIDATION[name]), use_cache=False)
    true, est = field.info["true_err"], field.info["est_err"]
    quantities = [q for q in true if q != "divergence"]
    assert {"value", "gradient"} <= set(quantities)
    for q in quantities:
        assert 1 <= est[q] / true[q] <= 10, (q, est[q], true[q])


def test_the_reported_solution_is_the_finest_of_three_and_ref_err_is_its_estimate():
    problem = ReferenceProblem("poisson", DISC, exact="cos(pi*(x**2+y**2)/2)", dirichlet="0",
                               degree=2, mesh_size=0.1)
    field = fem.solve_reference(problem, use_cache=False)
    seq = field.info["sequence"]
    assert [s["n_elements"] for s in seq] == [seq[0]["n_elements"] // 4 ** i for i in range(3)]
    assert field.info["mesh_size"] == seq[0]["mesh_size"] and field.info["degree"] == 2
    x = disc_points(3000, 0.999)
    u = AnalyticField.from_text("cos(pi*(x**2+y**2)/2)", 2)
    error = np.abs(field.value(x) - u.value(x))[:, 0]
    est = field.ref_err(x, "value")
    assert 1 <= est.max() / error.max() <= 10   # also at points that are not sample points
    red = field.info["reduction"]["value"]["far"]
    np.testing.assert_allclose(est, red["factor"] * field.difference(x, "value"), rtol=1e-12)
    assert red["converged"] and 0 < red["rho"] < 0.5
    np.testing.assert_array_equal(field.ref_err(x, "laplacian"), 0.0)  # -f is exact
    np.testing.assert_allclose(field.laplacian(x)[:, 0], u.laplacian(x)[:, 0], atol=1e-12)
    assert field.info["reference_limited"]  # 1e-6 is out of reach at this fixed size


def test_exactly_represented_fields_have_a_round_off_estimate():
    """Poiseuille flow is in the Taylor-Hood P2 space: every level reproduces it."""
    channel = {"kind": "rectangle", "bounds": [[0, 2], [0, 1]]}
    problem = ReferenceProblem("stokes", channel, exact_velocity=["y*(1 - y)", "0"],
                               exact_pressure="-2*x + 2", degree=2, mesh_size=0.125)
    field = fem.solve_reference(problem, use_cache=False)
    for q in ("value", "gradient", "pressure_value", "pressure_gradient"):
        assert field.info["est_err"][q] < 1e-9 and field.info["true_err"][q] < 1e-9, q


@pytest.mark.parametrize("domain, conditions, exponent, n_points", [
    ({"kind": "lshape"}, {"dirichlet": "0"}, 2 / 3, 1),
    ({"kind": "lshape"}, {"neumann": {"reentrant": "0"}, "dirichlet": {"outer": "0"}}, 2 / 3, 1),
    (DISC, {"dirichlet": {"upper": "0"}, "neumann": {"lower": "0"}}, 1 / 2, 2),
    (DISC, {"robin": ["1 + y", "x"]}, math.inf, 0),
    (SQUARE, {"dirichlet": {"left": "0", "right": "0"}, "neumann": "0"}, math.inf, 0),
    ({"kind": "annulus", "center": [0, 0], "inner": 0.3, "outer": 1.0}, {"dirichlet": "0"},
     math.inf, 0),
])
def test_corner_and_junction_singularities(domain, conditions, exponent, n_points):
    problem = ReferenceProblem("poisson", domain, f="1", **conditions)
    lam, points = fem.singularities(problem, fem.build_mesh(domain, 1 / 16))
    assert lam == pytest.approx(exponent, rel=1e-3) and len(points) == n_points


def test_stokes_singularities_re_entrant_corner_and_lid():
    lshape = ReferenceProblem("stokes", {"kind": "lshape"}, velocity=["0", "0"], f=["1", "0"])
    lam, points = fem.singularities(lshape, fem.build_mesh({"kind": "lshape"}, 1 / 8))
    assert lam == pytest.approx(0.5445, abs=1e-4)     # Dauge 1989 at 3 pi / 2
    np.testing.assert_allclose(points, [[0.0, 0.0]], atol=1e-12)
    cavity = ReferenceProblem("stokes", SQUARE, velocity={"top": ["1", "0"], "*": ["0", "0"]})
    lam, points = fem.singularities(cavity, fem.build_mesh(SQUARE, 1 / 8))
    assert lam == 0 and sorted(map(tuple, points)) == [(0.0, 1.0), (1.0, 1.0)]


def test_the_singular_zone_gets_its_own_factor():
    """Away from the L-shape's corner the estimate is not inflated by the corner's."""
    problem = ReferenceProblem("poisson", {"kind": "lshape"}, exact=SINGULAR, degree=2,
                               mesh_size=1 / 32)
    field = fem.solve_reference(problem, use_cache=False)
    red = field.info["reduction"]["gradient"]
    assert not red["near"]["converged"] and red["far"]["converged"]
    assert red["near"]["factor"] > 3 * red["far"]["factor"]
    near = 0.01 * np.c_[np.cos(np.linspace(0.2, 4.5, 20)), np.sin(np.linspace(0.2, 4.5, 20))]
    far = np.c_[np.full(20, -0.7), np.linspace(-0.6, 0.6, 20)]
    assert field.near(near).all() and not field.near(far).any()
    assert field.ref_err(near, "gradient").min() > 10 * field.ref_err(far, "gradient").max()
    u = AnalyticField.from_text(SINGULAR, 2)
    error = np.linalg.norm(field.gradient(far) - u.gradient(far), axis=2)[:, 0]
    assert 1 <= field.ref_err(far, "gradient").max() / error.max() <= 10


def test_points_on_and_outside_the_curved_wall_are_evaluated_and_counted(tmp_path):
    problem = ReferenceProblem("poisson", DISC, exact="cos(pi*(x**2+y**2)/2)", degree=2,
                               mesh_size=0.3)
    field = fem.solve_reference(problem, use_cache=False)
    mesh = field.levels[0]["u"].basis.mesh
    th = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    ring = np.c_[np.cos(th), np.sin(th)]
    x = np.vstack([ring, (1 + 1e-4) * ring, (1 + 1e-2) * ring, mesh.p.T,
                   mesh.p[:, mesh.facets].mean(axis=1).T])
    values, grads = field.value(x), field.gradient(x)
    assert np.isfinite(values).all() and np.isfinite(grads).all()
    assert 100 <= field.n_outside_last <= 150  # the r > 1 rings, and some of r = 1
    assert np.isfinite(field.ref_err(x, "gradient")).all()
    np.testing.assert_allclose(values[:50, 0], 0.0, atol=1e-4)  # u = 0 on the circle
    field.write_vtu(tmp_path / "wall.vtu", x, {"ring": np.arange(len(x))})
    back = meshio.read(tmp_path / "wall.vtu")
    np.testing.assert_array_equal(back.point_data["value"], values[:, 0])
    assert set(back.point_data) == {"value", "ref_err_value", "ref_err_gradient", "ring"}


# --- boundary conditions -----------------------------------------------------------------------

QUAD = "x**2 - 2*x*y + 3*y + 1"  # in P2: every boundary condition is reproduced exactly


@pytest.mark.parametrize("conditions", [
    {"dirichlet": {"left": QUAD, "right": QUAD}, "neumann": {"top": "-2*x + 3", "*": "2*x - 3"}},
    {"dirichlet": {"left": QUAD}, "neumann": {"bottom": "2*x - 3"},
     "robin": {"top": [2, f"2*({QUAD}) - 2*x + 3"], "right": ["2", f"2*({QUAD}) + 2 - 2*y"]}},
    {"neumann": {"left": "2*y", "right": "2 - 2*y", "bottom": "2*x - 3", "top": "-2*x + 3"}},
])
def test_boundary_conditions_reproduce_a_quadratic(conditions):
    problem = ReferenceProblem("poisson", SQUARE, exact=QUAD, degree=2, mesh_size=0.25,
                               **conditions)
    field = fem.solve_reference(problem, use_cache=False)
    x = RNG.random((200, 2))
    exact = AnalyticField.from_text(QUAD, 2)
    np.testing.assert_allclose(field.value(x), exact.value(x), atol=1e-10)
    np.testing.assert_allclose(field.gradient(x), exact.gradient(x), atol=1e-9)


def test_bad_conditions_and_data_raise_one_line_errors():
    bad = [dict(dirichlet={"nowhere": "0"}), dict(dirichlet={"left": "0"}),
           dict(dirichlet="0", neumann="1"), dict(f="__import__('os')"), dict(robin=["1"])]
    for kwargs in bad:
        with pytest.raises(FEMError) as info:
            fem.solve_reference(ReferenceProblem("poisson", SQUARE, degree=1, mesh_size=0.5,
                                                 **kwargs), use_cache=False)
        assert "\n" not in str(info.value)
    with pytest.raises(FEMError, match="valid"):
        ReferenceProblem.from_dict({"kind": "poisson", "domain": SQUARE, "colour": 1})
    with pytest.raises(FEMError, match="kind"):
        ReferenceProblem("wave", SQUARE)


def test_problem_round_trips_through_json():
    problem = ReferenceProblem("stokes", SQUARE, velocity={"top": ["1", "0"], "*": ["0", "0"]},
                               degree=2, mesh_size=0.25)
    assert ReferenceProblem.from_dict(json.loads(json.dumps(problem.to_dict()))) == problem


# --- Stokes and heat ---------------------------------------------------------------------------

def test_stokes_poiseuille_is_reproduced():
    channel = {"kind": "rectangle", "bounds": [[0, 2], [0, 1]]}
    problem = ReferenceProblem("stokes", channel, exact_velocity=["4*y*(1-y)", "0"],
                               exact_pressure="8*(1 - x)", degree=2, mesh_size=0.25)
    field = fem.solve_reference(problem, use_cache=False)
    x = RNG.random((500, 2)) * [2, 1]
    v = field.value(x)
    np.testing.assert_allclose(v[:, 0], 4 * x[:, 1] * (1 - x[:, 1]), atol=1e-10)
    np.testing.assert_allclose(v[:, 1], 0, atol=1e-10)
    np.testing.assert_allclose(field.pressure.value(x)[:, 0], 8 * (1 - x[:, 0]), atol=1e-9)
    np.testing.assert_allclose(field.laplacian(x), [[-8.0, 0.0]] * 500, atol=1e-8)
    np.testing.assert_array_equal(field.divergence(x), 0.0)
    assert field.ref_err(x, "divergence").max() < 1e-10
    assert field.is_vector and field.n_components == 2


def test_lid_driven_cavity():
    """Stokes flow in the driven cavity: the primary eddy's centre on x = 1/2 lies at y = 0.765
    (Shankar & Deshpande 2000, Annu. Rev. Fluid Mech. 32, 93, creeping flow; P4 on h = 1/32
    gives 0.76503); the lid's corners are singular (discontinuous data), their zone's estimate
    does not converge."""
    problem = ReferenceProblem("stokes", SQUARE, velocity={"top": ["1", "0"], "*": ["0", "0"]},
                               degree=3, mesh_size=1 / 16)
    field = fem.solve_reference(problem, use_cache=False)
    y = np.linspace(0.6, 0.9, 3001)
    u = field.value(np.c_[np.full_like(y, 0.5), y])
    assert abs(y[np.argmin(np.abs(u[:, 0]))] - 0.765) < 1e-3
    assert np.abs(u[:, 1]).max() < 1e-3                     # symmetric about x = 1/2
    assert field.info["singular_exponent"] == 0.0
    assert not field.info["reduction"]["value"]["near"]["converged"]
    corner, centre = np.array([[0.98, 0.98], [0.02, 0.98]]), np.array([[0.5, 0.3]])
    assert field.ref_err(corner, "value").min() > 100 * field.ref_err(centre, "value").max()


def test_heat_with_the_exact_solution_at_the_final_time_only():
    """An exact without t is u(T): not boundary data (these are 0 here), not a source."""
    exact = "exp(-2*pi**2*0.05)*sin(pi*x)*sin(pi*y)"
    problem = ReferenceProblem("heat", SQUARE, initial="sin(pi*x)*sin(pi*y)", time=0.05,
                               exact=exact, degree=3, mesh_size=0.125, dt=0.005)
    field = fem.solve_reference(problem, use_cache=False)
    true, est = field.info["true_err"], field.info["est_err"]
    assert true["value"] < 1e-4 and field.info["sequence"][0]["steps"] == 64
    for q in ("value", "gradient", "laplacian"):
        assert 1 <= est[q] / true[q] <= 10, q
    x = RNG.random((100, 2))
    u = AnalyticField.from_text(exact, 2)
    np.testing.assert_allclose(field.laplacian(x), u.laplacian(x), atol=0.05)


def test_heat_data_in_t():
    """Source and Dirichlet data from an exact u(x, t), Neumann data that depend on t."""
    exact = "exp(-t)*cos(x + 2*y) + t*x"
    problem = ReferenceProblem("heat", SQUARE, time=0.5, exact=exact, degree=3,
                               mesh_size=0.125, dirichlet={"left": exact, "right": exact,
                                                          "bottom": exact},
                               neumann={"top": "-2*exp(-t)*sin(x + 2)"})
    field = fem.solve_reference(problem, use_cache=False)
    x = RNG.random((200, 2))
    u = AnalyticField.from_text(exact, 2, t=0.5)
    np.testing.assert_allclose(field.value(x), u.value(x), atol=1e-4)
    assert field.info["true_err"]["value"] < 1e-4


# --- mesh files and the cache ------------------------------------------------------------------

def test_mesh_file_with_physical_groups(tmp_path):
    m = MeshTri1.init_tensor(np.linspace(0, 2, 9), np.linspace(0, 1, 5)).with_defaults()
    walls = np.r_[m.boundaries["bottom"], m.boundaries["top"]]
    ends = np.r_[m.boundaries["left"], m.boundaries["right"]]
    tags = np.r_[np.full(len(walls), 2), np.full(len(ends), 3)]
    path = tmp_path / "channel.msh"
    meshio.write(path, meshio.Mesh(
        np.c_[m.p.T, np.zeros(m.p.shape[1])],
        [("line", m.facets[:, np.r_[walls, ends]].T), ("triangle", m.t.T)],
        cell_data={"gmsh:physical": [tags, np.ones(m.nelements, int)],
                   "gmsh:geometrical": [tags, np.ones(m.nelements, int)]},
        field_data={"wall": np.array([2, 1]), "ends": np.array([3, 1]),
                    "fluid": np.array([1, 2])}), file_format="gmsh22", binary=False)
    problem = ReferenceProblem("poisson", {"kind": "mesh", "file": str(path)}, exact=QUAD,
                               dirichlet={"ends": QUAD}, neumann={"wall": "(2*y - 1)*(3 - 2*x)"},
                               degree=2)
    field = fem.solve_reference(problem, use_cache=False)
    x = RNG.random((100, 2)) * [2, 1]
    np.testing.assert_allclose(field.value(x), AnalyticField.from_text(QUAD, 2).value(x),
                               atol=1e-10)


def test_unreadable_and_boundaryless_meshes_raise(tmp_path):
    junk = tmp_path / "junk.msh"
    junk.write_text("this is not a mesh\n")
    surface = tmp_path / "surface.vtu"  # the closed surface of a tetrahedron: no boundary
    meshio.write(surface, meshio.Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
                                      [("triangle", np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3],
                                                              [1, 2, 3]]))]))
    twice = tmp_path / "twice.vtu"      # every edge shared by the triangle and its copy
    meshio.write(twice, meshio.Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]),
                                    [("triangle", np.array([[0, 1, 2], [0, 1, 2]]))]))
    for path, match in ((junk, "cannot read"), (tmp_path / "missing.msh", "cannot read"),
                        (surface, "do not lie in one plane"), (twice, "no boundary")):
        with pytest.raises(FEMError, match=match) as info:
            fem.solve_reference(ReferenceProblem("poisson", {"kind": "mesh", "file": str(path)}),
                                cache_dir=tmp_path)
        assert "\n" not in str(info.value)


def test_second_solve_hits_the_cache(tmp_path):
    problem = ReferenceProblem("stokes", SQUARE, exact_velocity=["4*y*(1-y)", "0"],
                               exact_pressure="8*(0.5 - x)", degree=2, mesh_size=0.25)
    x = RNG.random((50, 2))
    first = fem.solve_reference(problem, cache_dir=tmp_path)
    solves = fem.FEMField.solves
    second = fem.solve_reference(problem, cache_dir=tmp_path)
    assert fem.FEMField.solves == solves and second.info["cached"]
    for q in ("value", "gradient", "laplacian"):
        np.testing.assert_array_equal(getattr(first, q)(x), getattr(second, q)(x))
        np.testing.assert_array_equal(first.ref_err(x, q), second.ref_err(x, q))
    np.testing.assert_array_equal(first.pressure.value(x), second.pressure.value(x))
    entries = refcache.cache_list(tmp_path)
    assert len(entries) == 1 and entries[0]["kind"] == "stokes"
    assert meshio.read(tmp_path / f"{entries[0]['key']}.vtu").point_data["u"].shape[1] == 2
    changed = ReferenceProblem.from_dict(problem.to_dict() | {"mesh_size": 0.5})
    fem.solve_reference(changed, cache_dir=tmp_path)
    assert fem.FEMField.solves > solves
    assert refcache.cache_clear(tmp_path) == 2 and refcache.cache_list(tmp_path) == []


# --- resource guards (issue 10): refused before anything is built, in one line ----------------

def _refused(match: str, build) -> str:
    with pytest.raises(FEMError, match=match) as info:
        build()
    assert "\n" not in str(info.value)
    return str(info.value)


def test_too_many_unknowns_are_refused_before_any_mesh_is_built(monkeypatch):
    monkeypatch.setattr(fem, "build_mesh", lambda *a, **k: pytest.fail("a mesh was built"))
    text = _refused("mesh_size = 1e-05 with degree 2 on the disc needs about",
                    lambda: ReferenceProblem("poisson", DISC, f="1", mesh_size=1e-5))
    assert "max_dofs = 4e+05" in text
    _refused("the automatic mesh_size 0.0625 with degree 2 on the rectangle needs about",
             lambda: ReferenceProblem("poisson", {"kind": "rectangle",
                                                  "bounds": [[0, 1e4], [0, 1]]}, f="1"))
    _refused("needs about", lambda: ReferenceProblem("stokes", SQUARE, velocity=["0", "0"],
                                                     degree=4, mesh_size=1 / 200))


@pytest.mark.parametrize("domain, h, degree", [
    (SQUARE, 1 / 16, 3), ({"kind": "box", "bounds": [[0, 1], [0, 2], [0, 1]]}, 1 / 4, 2),
    ({"kind": "lshape"}, 1 / 8, 4), ({"kind": "interval", "bounds": [0, 3]}, 0.1, 2),
    (DISC, 0.1, 2), ({"kind": "annulus", "center": [0, 0], "inner": 0.4, "outer": 1.0}, 0.1, 3),
    ({"kind": "ball", "center": [0, 0, 0], "radius": 1.0}, 0.25, 2)])
def test_the_estimate_of_unknowns_matches_the_solve(domain, h, degree):
    """Exact on the structured domains, within 25 % (and never below) on the curved ones."""
    problem = ReferenceProblem("poisson", domain, f="1", degree=degree, mesh_size=h)
    mesh = fem.build_mesh(domain, 4 * h, 2)
    actual = fem.solve_discrete(problem, mesh, degree)["u"].dofs.size
    estimate = fem.estimate_dofs(problem, 4 * h, degree, 2)
    if domain["kind"] in ("rectangle", "box", "lshape", "interval"):
        assert estimate == actual
    else:
        assert actual <= estimate <= 1.25 * actual


def test_max_dofs_beyond_the_ceiling_needs_the_override(monkeypatch):
    monkeypatch.delenv("SPHVERIFY_MAX_DOFS", raising=False)
    _refused(r"max_dofs = 1e\+12 is above the ceiling 2e\+07 .set the environment variable "
             "SPHVERIFY_MAX_DOFS", lambda: ReferenceProblem("poisson", SQUARE, f="1",
                                                            max_dofs=10**12))
    monkeypatch.setenv("SPHVERIFY_MAX_DOFS", "2e12")
    assert ReferenceProblem("poisson", SQUARE, f="1", max_dofs=10**12).max_dofs == 10**12
    monkeypatch.setenv("SPHVERIFY_MAX_DOFS", "lots")
    _refused("SPHVERIFY_MAX_DOFS must be a number", lambda: ReferenceProblem(
        "poisson", SQUARE, f="1", max_dofs=10**12))


def test_heat_time_steps_are_bounded():
    _refused(r"time / dt = 1e\+09 / 0.001 = 1e\+12 time steps \(limit 1e\+05\)",
             lambda: ReferenceProblem("heat", SQUARE, initial="0", time=1e9, dt=1e-3))
    long = ReferenceProblem("heat", SQUARE, initial="x*(1 - x)", time=1e9, degree=1,
                            mesh_size=0.25)           # automatic dt: 64 steps, however long
    assert fem.solve_reference(long, use_cache=False).info["sequence"][0]["steps"] == 64


@pytest.mark.parametrize("kwargs, match", [
    (dict(kind="poisson", f="sqrt(x - 2)"), r"f = 'sqrt\(x - 2\)' is not a finite real number"
                                            r" at x = \("),
    (dict(kind="poisson", f="1", dirichlet={"left": "log(x - 1)", "*": "0"}),
     r"dirichlet = 'log\(x - 1\)' is not a finite real number at x = \(0, "),
    (dict(kind="poisson", f="1", dirichlet={"left": "0"}, neumann={"*": "1/y"}),
     "neumann = '1/y' is not a finite"),
    (dict(kind="poisson", f="1", robin=["sqrt(-1 - x)", "0"]), "robin alpha"),
    (dict(kind="poisson", f="log(-1)*x"), "is complex"),
    (dict(kind="heat", initial="1/(x - 0.5)", time=0.1), r"initial = '1/\(x - 0.5\)'"),
    (dict(kind="heat", initial="0", f="log(t - 0.05)", time=0.1), r"at x = \(.*\), t = 0$"),
    (dict(kind="stokes", velocity=["0", "sqrt(y - 2)"]), r"velocity\[1\] = 'sqrt\(y - 2\)'"),
])
def test_non_finite_data_are_refused_where_sampled(kwargs, match):
    problem = ReferenceProblem(domain=SQUARE, degree=2, mesh_size=0.25, **kwargs)
    _refused(match, lambda: fem.solve_reference(problem, use_cache=False))


def test_a_mesh_file_is_refused_by_its_size_before_it_is_read(tmp_path, monkeypatch):
    big = tmp_path / "big.msh"
    m = MeshTri1.init_tensor(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    meshio.write(big, meshio.Mesh(m.p.T, [("triangle", m.t.T)]), file_format="gmsh22")
    monkeypatch.setattr(fem, "MAX_MESH_BYTES", big.stat().st_size - 1)
    monkeypatch.setattr(meshio, "read", lambda *a, **k: pytest.fail("the file was read"))
    problem = ReferenceProblem("poisson", {"kind": "mesh", "file": str(big)}, f="1")
    _refused(r"big.msh has 0 MB \(limit 0 MB\); not read",
             lambda: fem.solve_reference(problem, cache_dir=tmp_path))
    for path in (tmp_path, Path("/dev/zero")):
        problem = ReferenceProblem("poisson", {"kind": "mesh", "file": str(path)}, f="1")
        _refused("is not a regular file", lambda p=problem: fem.solve_reference(p, use_cache=False))


def test_the_cli_refuses_an_oversized_reference_with_exit_2(tmp_path, capsys):
    from sphverify.cli import main

    scene = tmp_path / "big.toml"
    scene.write_text(textwrap.dedent("""
        name = "big"
        dim = 2
        [domain]
        kind = "disc"
        center = [0.0, 0.0]
        radius = 1.0
        [field]
        kind = "poisson"
        f = "1"
        mesh_size = 1e-5
        [discretization]
        kernels = ["wendland-c4"]
        h = [0.2, 0.1]
        h_over_eps = 3.0
        [study]
        operators = ["interpolation"]
        treatments = ["truncation"]
    """))
    assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--executor", "serial",
                 "--no-figures"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mesh_size = 1e-05" in err[0] and "unknowns" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("points, cells, match", [
    ([[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1, 1], [1, 2, 3]], "1 element.s. of zero area"),
    ([[0, 0], [1, 0], [2, 0], [1, 1]], [[0, 1, 2], [1, 3, 2]], "element 0, nodes .0, 1, 2."),
    ([[0, 0], [np.nan, 0], [0, 1]], [[0, 1, 2]], "not finite"),
    # skfem keeps x and y: this roof was read as the flat square beneath it
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 0.3]],
     [[0, 1, 4], [1, 3, 4], [3, 2, 4], [2, 0, 4]], "do not lie in one plane .the nodes' z"),
    # a node of no element: a row without a term in the stiffness matrix (it also widened the
    # particles' bounding box to the stray node)
    ([[0, 0], [1, 0], [0, 1], [50, 50]], [[0, 1, 2]], "1 node.s. belong to no element .the "
     "first: node 3 at .50.0, 50.0.."),
    # overlapping or repeated elements: the assembly counted the overlap twice, silently
    ([[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1, 2], [1, 3, 2], [0, 1, 3]],
     "elements' area 1.5 exceeds the 0.5 their boundary encloses: elements overlap or repeat"),
    ([[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1, 2], [1, 3, 2], [2, 1, 0]], "overlap or repeat"),
])
def test_a_degenerate_or_non_finite_mesh_is_one_line(tmp_path, points, cells, match):
    """A repeated node gave "Factor is exactly singular" from the solve, a NaN node a traceback
    from sizing the particle lattice."""
    path = tmp_path / "bad.msh"
    p = np.asarray(points, float)
    p = p if p.shape[1] == 3 else np.column_stack([p, np.zeros(len(p))])
    meshio.write(path, meshio.Mesh(p, [("triangle", np.asarray(cells))]), file_format="gmsh22")
    with pytest.raises(FEMError, match=match) as info:
        fem.build_mesh({"kind": "mesh", "file": str(path)})
    assert "\n" not in str(info.value)


def test_an_element_of_a_node_the_file_lacks_is_one_line(tmp_path):
    """An IndexError traceback from the check of the elements' measures."""
    path = tmp_path / "bad.vtu"
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    meshio.write(path, meshio.Mesh(p, [("triangle", np.array([[0, 1, 7]]))]))
    with pytest.raises(FEMError, match="element 0 refers to node 7, and the file has 3 nodes"):
        fem.build_mesh({"kind": "mesh", "file": str(path)})


@pytest.mark.parametrize("mesh", ["square-p1", "square-p2", "holed", "cube", "interval"])
def test_a_proper_mesh_encloses_its_elements(mesh):
    """The overlap check is not a refusal of every mesh: its boundary's enclosed measure is the
    elements' sum on meshes with a hole, of quadratic elements, in 1-3 D."""
    from skfem import MeshLine, MeshTet, MeshTri, MeshTri2

    m = {"square-p1": lambda: MeshTri.init_sqsymmetric().refined(2),
         "square-p2": lambda: MeshTri2.from_mesh(MeshTri.init_sqsymmetric().refined(2)),
         "holed": lambda: _holed(),
         "cube": lambda: MeshTet.init_tensor(*[np.linspace(0, 1, 4)] * 3),
         "interval": lambda: MeshLine(np.linspace(0, 2, 7))}[mesh]()
    fem._check_overlap(m, "mesh")


def _holed():
    from skfem import MeshTri

    m = MeshTri.init_tensor(np.linspace(0, 3, 4), np.linspace(0, 3, 4))
    centre = np.abs(m.p[:, m.t].mean(axis=1) - 1.5).max(axis=0) < 0.5
    return MeshTri(m.p, m.t[:, ~centre]).remove_unused_nodes()


@pytest.mark.parametrize("data, match", [
    ({"dirichlet": {"left": "exp(y) +"}}, "dirichlet.left: field expression"),
    ({"dirichlet": {"back": "1"}, "neumann": "0"}, "unknown boundary tag 'back'"),
    ({"dirichlet": {"left": "1"}}, "boundary facets have no condition"),
    ({"exact": "x*y", "degree": 9}, "no degree-9 Lagrange element"),
    # the mean-value constraint absorbed the imbalance: the solution of -lap u = f - 1, silently
    ({"f": "1", "neumann": "0"}, "pure Neumann data must balance.*here it is 1 "),
    ({"f": "0", "neumann": {"left": "1", "*": "0"}}, "pure Neumann data must balance"),
    # alpha = 0 everywhere: a pure Neumann problem without its constraint (1e14 from the solve)
    ({"f": "0", "robin": ["0", "1"]}, "that is a pure Neumann problem"),
    ({"f": "0", "robin": ["x - 0.5", "1"]}, "negative on its wall .down to -0.5."),
])
def test_a_problem_the_solve_would_refuse_is_refused_before_it(data, match, monkeypatch):
    """These were found by the solve in a worker, after the scene had been accepted; the
    command line then printed the solver's line without the scene's file and key."""
    problem = ReferenceProblem("poisson", SQUARE, **data)
    monkeypatch.setattr(fem, "solve_discrete", lambda *a, **k: pytest.fail("solved"))
    with pytest.raises(FEMError, match=match):
        fem.check_problem(problem)


@pytest.mark.parametrize("domain, f, g", [
    (SQUARE, "exp(3*x)*cos(pi*y)", "0"),
    # balanced data whose coarsest P2 ball has an imbalance of 9e-6 of its own, its geometry's
    ({"kind": "ball", "center": [0, 0, 0], "radius": 1.0}, "-2",
     "x*(exp(x)*sin(y) + 2*x) + y*exp(x)*cos(y) + 0*z"),
])
def test_balanced_pure_neumann_data_are_accepted(domain, f, g):
    fem.check_problem(ReferenceProblem("poisson", domain, f=f, neumann=g))


@pytest.mark.parametrize("velocity, refused", [
    (["x", "0"], True),                       # 1 in through no wall, out through x = 1
    (["4*y*(1 - y)", "0"], False),            # Poiseuille: in at x = 0, out at x = 1
    (["sin(pi*x)*cos(pi*y)", "-cos(pi*x)*sin(pi*y)"], False),
    # zero on every wall up to round-off: a flux of 7.8e-17 of 7.8e-17 was refused before
    (["sin(pi*x)*sin(pi*y)", "0"], False),
])
def test_stokes_velocity_data_with_a_net_flux_are_refused(velocity, refused):
    """A velocity whose boundary data carry a net flux can be no divergence-free field: the
    solve returned one with errors of 70 in values of 1, for the estimate alone to tell."""
    problem = ReferenceProblem("stokes", SQUARE, velocity=velocity)
    if refused:
        with pytest.raises(FEMError, match="no net flux, oint v.n ds = 0 .div v = 0.; here it "
                                           "is 1 "):
            fem.check_problem(problem)
    else:
        fem.check_problem(problem)


STOKES_V = ["2*x**2*(1 - x)**2*y*(1 - y)*(1 - 2*y)", "-2*x*(1 - x)*(1 - 2*x)*y**2*(1 - y)**2"]


@pytest.mark.parametrize("kind, data, match", [
    ("poisson", {"exact": "sin(x)*exp(y)", "f": "1"}, r"f = 1 but the exact solution gives 0 "),
    ("poisson", {"exact": "x**2 + y**2", "f": "4"}, r"f = 4 but the exact solution gives -4 "),
    ("stokes", {"exact_velocity": STOKES_V, "exact_pressure": "x", "f": ["0", "0"]},
     r"f\[0\] = 0 but the exact solution gives "),
    ("stokes", {"exact_velocity": ["sin(pi*x)*sin(pi*y)", "0"], "f": ["0", "0"]},
     r"div exact_velocity = 0 but the exact solution gives "),
    ("heat", {"exact": "exp(-t)*x*y", "f": "0", "time": 0.1},
     r"f = 0 but the exact solution gives .* at t = 0$"),
    ("heat", {"exact": "t + x*y", "f": "1 + t", "time": 0.1},
     r"f = 1.1 but the exact solution gives 1 .* at t = 0.1$"),
])
def test_an_exact_solution_of_another_problem_is_refused(kind, data, match, monkeypatch):
    """f and exact both given: the solve uses f and reports its error against exact, so an
    exact that does not solve f (a sign, a forgotten term, a field that is not divergence-free)
    would report the error of another problem. Before, it was accepted."""
    monkeypatch.setattr(fem, "solve_discrete", lambda *a, **k: pytest.fail("solved"))
    with pytest.raises(FEMError, match=match):
        fem.check_problem(ReferenceProblem(kind, SQUARE, **data))


@pytest.mark.parametrize("kind, data", [
    ("poisson", {"exact": "sin(x)*exp(y)", "f": "0"}),
    ("poisson", {"exact": "x**2 + y**2", "f": "-4"}),
    ("heat", {"exact": "exp(-t)*x*y", "f": "-exp(-t)*x*y", "time": 0.1}),
    ("stokes", {"exact_velocity": STOKES_V, "f": ["0", "0"]}),     # no pressure: div v alone
])
def test_an_exact_solution_of_the_problem_is_accepted(kind, data):
    fem.check_problem(ReferenceProblem(kind, SQUARE, **data))


def test_a_mesh_file_is_read_once_per_version(tmp_path, monkeypatch):
    """A scene on a mesh file read it for each use while it loaded (its bounds, its geometry,
    its reference check), twice in each build_mesh (for its size, then for the mesh); a changed
    file is read again."""
    path = tmp_path / "tri.msh"

    def write(points):
        meshio.write(path, meshio.Mesh(np.asarray(points, float),
                                       [("triangle", np.array([[0, 1, 2]]))]),
                     file_format="gmsh22")

    write([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    reads = []
    real = meshio.read
    monkeypatch.setattr(fem.meshio, "read", lambda *a, **k: reads.append(1) or real(*a, **k))
    domain = {"kind": "mesh", "file": str(path)}
    for _ in range(3):
        fem.build_mesh(domain)
    assert len(reads) == 1
    write([[0, 0, 0], [2, 0, 0], [0, 2.5, 0]])
    assert fem.build_mesh(domain).p.max() == 2.5 and len(reads) == 2
