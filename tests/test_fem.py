"""Finite-element references: convergence rates, error estimate, boundary data, Stokes, heat,
mesh files and the cache."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest
from skfem import Functional, MeshTri1

from sphverify import fem, refcache
from sphverify.fem import FEMError, ReferenceProblem
from sphverify.fields import AnalyticField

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

@pytest.mark.parametrize("domain, exact, h", [(SQUARE, "sin(pi*x)*sin(pi*y)", 1 / 8),
                                              (DISC, "cos(pi*(x**2+y**2)/2)", 0.2)])
def test_ref_err_estimates_the_first_solution_and_bounds_the_reported_one(domain, exact, h):
    problem = ReferenceProblem("poisson", domain, exact=exact, degree=2, mesh_size=h)
    field = fem.solve_reference(problem, use_cache=False)
    x = disc_points(3000, 0.999) if domain is DISC else RNG.random((3000, 2))
    u = AnalyticField.from_text(exact, 2)
    coarse = field.coarse()
    for q, err in (("value", lambda f: np.abs(f.value(x) - u.value(x))[:, 0]),
                   ("gradient", lambda f: np.linalg.norm(f.gradient(x) - u.gradient(x),
                                                         axis=2)[:, 0])):
        est = field.ref_err(x, q)
        ratio = est.max() / err(coarse).max()
        assert 1 / 3 < ratio < 3, (q, ratio)
        assert est.max() > err(field).max()  # conservative for the reported solution
    assert field.info["degree"] == 3 and field.info["coarse_degree"] == 2
    assert field.info["true_err"]["gradient"] < field.info["est_err"]["gradient"]
    assert field.info["reference_limited"]  # 1e-6 is out of reach at this fixed size
    np.testing.assert_array_equal(field.ref_err(x, "laplacian"), 0.0)  # -f is exact
    np.testing.assert_allclose(field.laplacian(x)[:, 0], u.laplacian(x)[:, 0], atol=1e-12)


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


def test_lshape_corner_singularity_shows_in_the_estimate():
    problem = ReferenceProblem("poisson", {"kind": "lshape"}, f="1", dirichlet="0", degree=2,
                               mesh_size=0.25)
    field = fem.solve_reference(problem, use_cache=False)
    corner = 0.02 * np.c_[np.cos(np.linspace(0.2, 4.5, 20)), np.sin(np.linspace(0.2, 4.5, 20))]
    far = np.c_[np.full(20, -0.5), np.linspace(-0.6, 0.6, 20)]
    assert field.ref_err(corner, "gradient").mean() > 3 * field.ref_err(far, "gradient").mean()
    assert np.isfinite(field.value(corner)).all()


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


def test_lid_driven_cavity_runs():
    problem = ReferenceProblem("stokes", SQUARE, velocity={"top": ["1", "0"], "*": ["0", "0"]},
                               degree=2, mesh_size=0.125)
    field = fem.solve_reference(problem, use_cache=False)
    x = RNG.random((400, 2))
    assert np.isfinite(field.value(x)).all() and np.isfinite(field.laplacian(x)).all()
    centre = field.value(np.array([[0.5, 0.9], [0.5, 0.2]]))[:, 0]
    assert centre[0] > 0 > centre[1]  # the lid drags the top forward, the return flow is below
    assert np.isfinite(field.ref_err(x, "divergence")).all()
    assert np.isfinite(field.pressure.gradient(x)).all()


def test_heat_crank_nicolson():
    exact = "exp(-2*pi**2*0.05)*sin(pi*x)*sin(pi*y)"
    problem = ReferenceProblem("heat", SQUARE, initial="sin(pi*x)*sin(pi*y)", time=0.05,
                               exact=exact, degree=2, mesh_size=0.125, dt=0.005)
    field = fem.solve_reference(problem, use_cache=False)
    true, est = field.info["true_err"], field.info["est_err"]
    assert true["value"] < 1e-4
    for q in ("value", "gradient", "laplacian"):
        assert true[q] < est[q], q
    x = RNG.random((100, 2))
    u = AnalyticField.from_text(exact, 2)
    np.testing.assert_allclose(field.laplacian(x), u.laplacian(x), atol=0.05)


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
    for path, match in ((junk, "cannot read"), (tmp_path / "missing.msh", "cannot read"),
                        (surface, "no boundary")):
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
