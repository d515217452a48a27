"""The shared parts treatments are built from: counted work (nothing a scene does not ask for),
mirror images on curved walls and at re-entrant corners, the corner ghosts' Neumann term
(docs/theory.md §4.12), pair-dependent values in the matrix view, the dummy layer and the
wall quadrature."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest

import sphverify as sv
import sphverify.boundary.context as context
from sphverify import boundary, study
from sphverify.fields import AnalyticField

THREE_OPS = ["interpolation", "gradient/standard", "laplacian/morris"]


def _counts(d: dict) -> dict[str, int]:
    """How often a run builds a dummy layer, a wall quadrature and the exact gamma."""
    spies = {name: mock.patch.object(context, name, wraps=getattr(context, name))
             for name in ("wall_nodes", "exact_gamma")}
    spies["layer"] = mock.patch.object(context.particles, "layer", wraps=context.particles.layer)
    started = {k: p.start() for k, p in spies.items()}
    try:
        sv.run(sv.scene_from_dict(d))
    finally:
        for p in spies.values():
            p.stop()
    return {k: s.call_count for k, s in started.items()}


@pytest.mark.parametrize("treatments,expected", [
    (["truncation", "shepard", "ghost-antisymmetric", "takeda", "takeda-gamma"],
     {"layer": 0, "wall_nodes": 0, "exact_gamma": 0}),
    (["adami2012", "marrone2011"], {"layer": 2, "wall_nodes": 0, "exact_gamma": 0}),
    (["boundary-integral"], {"layer": 0, "wall_nodes": 2, "exact_gamma": 0}),
    (["boundary-integral-analytic", "usaw", "boundary-integral"],
     {"layer": 0, "wall_nodes": 2, "exact_gamma": 2})])
def test_counted_work(make_scene_dict, treatments, expected):
    """No treatment builds a particle set or a boundary quadrature that the scene does not ask
    for, and those it asks for are built once per level (2 levels), shared by the treatments."""
    d = make_scene_dict(2, study={"operators": THREE_OPS, "treatments": treatments})
    assert _counts(d) == expected


def test_mirror_images_fill_the_outside_of_a_disc(make_scene_dict):
    """Reflection through the closest point of the circle, with the volume factor (R + d)/(R - d):
    one ghost per particle within a support radius of the wall, at 1 + d, and together they have
    the area of the outer shell of that width (to the staircase of the cells, 3 %)."""
    d = make_scene_dict(2, study={"operators": ["gradient/standard"],
                                  "treatments": ["ghost-antisymmetric"]})
    d["domain"] = {"kind": "disc", "center": [0.0, 0.0], "radius": 1.0}
    scene = sv.scene_from_dict(d)
    lv = scene.levels[1]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    img = boundary.images.images(s.domain, s.y, s.source_volume, s.radius, walls=True)
    r = np.linalg.norm(img.y, axis=1)
    assert (r > 1.0).all() and (r < 1.0 + s.radius).all()
    d = 1.0 - np.linalg.norm(s.y, axis=1)
    near = d < s.radius
    assert img.n == near.sum()
    src = img.source
    np.testing.assert_allclose(img.volume, s.source_volume[src] * (1 + d[src]) / (1 - d[src]),
                               rtol=1e-14)
    np.testing.assert_allclose(r, 1.0 + d[src], rtol=1e-14)
    shell = np.pi * ((1.0 + s.radius) ** 2 - 1.0)
    assert img.volume.sum() == pytest.approx(shell, rel=3e-2)
    # the level keeps the images within some target's support, in their order, and no other
    gap = np.linalg.norm(img.y[:, None, :] - s.x[None, :, :], axis=2).min(axis=1)
    kept = gap < s.radius
    assert 0 < s.images.n == kept.sum() < img.n
    np.testing.assert_array_equal(s.images.y, img.y[kept])
    np.testing.assert_array_equal(s.images.source, img.source[kept])
    # ... and their block is the pairs a search of the kept images alone gives, bit for bit
    fresh, cut = s.block(s.images.y, s.images.volume), s.image_block
    for a, b in [(fresh.pairs.indptr, cut.pairs.indptr), (fresh.pairs.indices, cut.pairs.indices),
                 (fresh.w, cut.w), (fresh.f, cut.f), (fresh.dx, cut.dx), (fresh.y, cut.y),
                 (fresh.volume, cut.volume)]:
        np.testing.assert_array_equal(a, b)
    assert fresh.pairs.n_sources == cut.pairs.n_sources == s.images.n


def test_re_entrant_corner_is_split_between_its_edges(make_scene_dict):
    """Outside the L-shape's re-entrant corner each edge fills the half nearer to it: no two
    ghosts coincide, none is inside, and the quadrant beside the corner within a support radius
    of its edges holds exactly the particles' lattice continued."""
    d = make_scene_dict(2, study={"operators": ["gradient/standard"],
                                  "treatments": ["ghost-antisymmetric"]})
    d["domain"] = {"kind": "lshape"}
    scene = sv.scene_from_dict(d)
    lv = scene.levels[1]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    y = boundary.images.images(s.domain, s.y, s.source_volume, s.radius, walls=True).y
    assert not s.domain.contains(y).any()
    assert len(np.unique(np.round(y / s.eps, 6), axis=0)) == len(y)
    quadrant = (y[:, 0] > 0) & (y[:, 1] < 0) & (y[:, 0] < 0.5) & (y[:, 1] > -0.5)
    near = quadrant & (np.minimum(y[:, 0], -y[:, 1]) < s.radius)
    cells = (np.arange(round(0.5 / s.eps)) + 0.5) * s.eps          # the lattice, continued
    gx, gy = np.meshgrid(cells, -cells, indexing="ij")
    lattice = np.minimum(gx, -gy) < s.radius
    assert near.sum() == lattice.sum()
    np.testing.assert_allclose(np.sort(y[near], axis=0), np.sort(
        np.stack([gx[lattice], gy[lattice]], 1), axis=0), atol=1e-12)


def test_corner_ghost_carries_the_neumann_cross_term(make_scene_dict):
    """docs/theory.md §4.12: the Neumann-corrected corner ghost is the C^2 double extension
    u(a, b) - 2a u_x(0, b) - 2b u_y(a, 0) + 4ab u_xy(0, 0), its dn taken from the extended field
    at the second foot (before, the foot mapped back onto the boundary dropped 4ab u_xy)."""
    text = "exp(x + 2*y) + x*y"
    d = make_scene_dict(2, field={"u": text, "boundary": "neumann"},
                        study={"operators": ["gradient/standard"],
                               "treatments": ["ghost-symmetric"]})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[0]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    u = AnalyticField.from_text(text, 2)
    m = boundary.get_treatment("ghost-symmetric").values(s, "images", u, boundary.Conditions.of(
        scene.field))
    got = m.apply(u.value(s.y))[:, 0]
    group = next(g for g in s.images.groups
                 if len(g.faces) == 2 and all(f.side < 0 and not f.periodic for f in g.faces))
    src = s.y[s.images.source[group.start:group.stop]]
    a, b = src[:, 0], src[:, 1]

    def grad(p):
        return u.gradient(p)[:, 0, :]
    zero = np.zeros_like(a)
    uxy = u.hessian(np.zeros((1, 2)))[0, 0, 0, 1]               # 2 e^0 + 1 = 3
    assert uxy == pytest.approx(3.0)
    expected = (u.value(src)[:, 0] - 2 * a * grad(np.stack([zero, b], 1))[:, 0]
                - 2 * b * grad(np.stack([a, zero], 1))[:, 1] + 4 * a * b * uxy)
    np.testing.assert_allclose(got[group.start:group.stop], expected, rtol=1e-8)
    assert np.abs(4 * a * b).max() > 1e-3                   # the term is not negligible here


def test_pair_values_are_in_the_matrix_view(make_scene_dict, matrix):
    """Takeda's pair-dependent ghost values fold into M u + c exactly: the matrix view equals
    the evaluation (1e-12), and the operator depends on u_i through its diagonal."""
    d = make_scene_dict(2, study={"operators": ["laplacian/morris"], "treatments": ["takeda"]})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[0]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    u = AnalyticField.from_text(scene.field["u"], 2)
    M, c = matrix(s, "takeda", "laplacian", "morris", u)
    blocks, maps = boundary.closure(boundary.get_treatment("takeda"), s, u)
    form = sv.operators.get_operator("laplacian", "morris")
    direct = study.evaluate(study.assemble(form, s, blocks), maps, u.value(s.y))[:, 0]
    np.testing.assert_allclose(M @ u.value(s.x)[:, 0] + c, direct, rtol=1e-12,
                               atol=1e-12 * np.abs(direct).max())
    assert np.abs(c).max() > 0


def test_dummy_layer_frames(make_scene_dict):
    """The dummy layer: outside, within one support radius; the foot is the closest boundary
    point (the corner beyond a corner), the normal points from the foot to the dummy."""
    for domain in ({"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]]},
                   {"kind": "annulus", "center": [0.0, 0.0], "inner": 0.4, "outer": 1.0}):
        d = make_scene_dict(2, study={"operators": ["gradient/standard"],
                                      "treatments": ["adami2012"]})
        d["domain"] = domain
        scene = sv.scene_from_dict(d)
        lv = scene.levels[0]
        s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
        lay = s.layer()[0]
        assert not s.domain.contains(lay.y).any()
        assert (lay.depth > 0).all() and (lay.depth < s.radius).all()
        np.testing.assert_allclose(lay.foot + lay.depth[:, None] * lay.normal, lay.y, atol=1e-12)
        np.testing.assert_allclose(s.domain.wall_distance(lay.foot), 0.0, atol=1e-12)


def test_the_layer_holds_the_dummies_some_target_reaches(make_scene_dict):
    """A dummy within no target's support gives nothing, so none is kept: every dummy pairs with
    some target (here the band's alone), and the kept dummies' block is a fresh search's."""
    from sphverify.operators import block

    d = make_scene_dict(2, study={"operators": ["gradient/standard"],
                                  "treatments": ["marrone2011"], "targets": "band"})
    d["domain"] = {"kind": "annulus", "center": [0.0, 0.0], "inner": 0.4, "outer": 1.0}
    scene = sv.scene_from_dict(d)
    lv = scene.levels[0]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps, gauss=3, band_only=True)
    lay, blk = s.layer()
    whole = context.particles.layer(s.domain, s.cell, s.radius, 3)
    assert 0 < lay.n < len(whole.x)
    assert np.array_equal(np.unique(blk.pairs.indices), np.arange(lay.n))
    fresh = block(s.x, lay.y, lay.volume, s.kernel, s.h)
    assert np.array_equal(fresh.pairs.indptr, blk.pairs.indptr)
    assert np.array_equal(fresh.pairs.indices, blk.pairs.indices)
    assert np.array_equal(fresh.w, blk.w)


def test_a_windowed_layer_is_the_whole_layer_cut():
    """particles.layer with ``near`` builds only the nodes whose every coordinate it keeps: the
    whole layer's nodes inside the window's reach, the same bits in the same order."""
    from sphverify.geometry import Box, make_domain
    from sphverify.window import inside, on_axis

    box = ((-0.1, 0.1), (-0.05, 0.12))
    for domain in (make_domain({"kind": "lshape"}),
                   Box((-0.5, 0.0), (0.5, 1.0), (True, False))):
        for gauss in (None, 3):
            whole = context.particles.layer(domain, 0.02, 0.05, gauss)
            cut = context.particles.layer(
                domain, 0.02, 0.05, gauss,
                near=lambda c, k, slack, d=domain: on_axis(c, k, box, d, 0.05 + slack))
            keep = inside(whole.x, box, domain, 0.05)
            assert 0 < keep.sum() < len(whole.x)
            assert np.array_equal(cut.x, whole.x[keep])
            assert np.array_equal(cut.volume, whole.volume[keep])
