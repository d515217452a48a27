"""Boundary quadrature on the walls, and the exact Shepard factor gamma(x) = int_Omega W_h(x - y).

**Wall quadrature.** The boundary integrals of a target x, oint f(y) W_h(x - y) dS, run over the
walls within its support. Each target gets its own nodes: on every wall piece (a flat face or a
polygon edge, a circle) the part within the support is split where |x - y| crosses a knot of the
kernel (r = k h, k = 1, 2, ...: every built-in kernel is a polynomial or smooth between them) and
each panel gets an 8-point Gauss-Legendre rule (in arc length on a flat wall, in angle on a
circle). So the integrals are exact to ~1e-12 on flat walls and circles alike for smooth data,
with no node where the target cannot see it. In 1-D the walls are points (the integral is the
value there). In 3-D the walls of a slab (a box walled on one axis, periodic on the other two:
``slab``) are infinite planes: the disc within the support around the target's foot is
integrated in polar coordinates, the radius split at the knots' circles sqrt((k h)^2 - d^2) and
graded towards the foot (8-point Gauss-Legendre per panel), the angle by the 16-point midpoint
rule (exponentially accurate for a smooth periodic integrand). On a face cut by edges (a box
walled on two or three axes) the disc is clipped to the face: the angle is split where the
support's circle crosses an edge and at the corners' directions, 8-point Gauss-Legendre on each
angular panel (split too where a knot's circle crosses an edge), and the radius runs to the
nearer of the circle and the edge along each ray, so every panel holds a smooth piece of the
integrand.

**Exact gamma.** In 1-D gamma(x) = H(x - lo) - H(x - hi), H(t) = int_-inf^t W. In 2-D
gamma(x) = int_0^(R h) W_h(r) 2 pi r sigma(x, r) dr, where sigma is the fraction of the circle of
radius r around x inside the domain: the circle crosses each wall where r equals the distance to
its line (or the circle's own intersection angles), so the arcs between the crossing angles are
wholly inside or outside and sigma is exact; the r-integral is split at the knots, at the walls'
distances and at the corners' (where sigma has a square-root or a kink) and each panel is mapped
by r = a + (b - a)(1 - cos pi t)/2, which makes the square-root ends smooth, with 16 Gauss points.
In a 3-D slab the sphere of radius r around x is cut by each wall plane at distance d < r into
a cap of area fraction (1 - d/r)/2 (Archimedes' hat-box theorem), and the caps of the two
parallel walls are disjoint, so sigma(r) = 1 - sum_walls (1 - min(d/r, 1))/2 and
gamma(x) = int_0^(R h) W_h(r) 4 pi r^2 sigma(r) dr, split at the knots and at the walls'
distances; r^2 sigma is a polynomial of r on each panel, so 16 Gauss points integrate it exactly
for the polynomial kernels. In a box walled on two or three axes sigma is found by
inclusion-exclusion over the walls beyond which the sphere reaches (two opposite walls never
share a point of it): sigma = 1 - sum caps + sum c2 - sum c3, with c2(a, b) the fraction beyond
two orthogonal planes at distances a and b, (1/(4 pi r)) int Phi(z) dz over |z| < Z =
sqrt(r^2 - a^2 - b^2), Phi(z) = arccos(a/rho) - arcsin(b/rho), rho = sqrt(r^2 - z^2) (the
sphere's area is r dz dphi, Archimedes again), and c3 the same over c < z < Z; the z-integral is
mapped by z = Z (1 - cos pi t)/2 (Phi has a square-root end at Z) with 16 points, and the
r-integral is split also at the edges' and corners' distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Box, Polygon, Sphere
from ..neighbors import INDEX, Pairs

__all__ = ["WallNodes", "wall_nodes", "nodes_per_target", "exact_gamma", "pieces", "slab"]

_G8 = np.polynomial.legendre.leggauss(8)
_G16 = np.polynomial.legendre.leggauss(16)
_ANGLES = 16                     # midpoint rule in the angle around a 3-D target's foot


def slab(periodic) -> bool:
    """True for a 3-D box walled on one axis only (the other two periodic): the 3-D walls the
    boundary quadrature and the exact gamma are built for."""
    return len(periodic) == 3 and sum(not p for p in periodic) == 1


@dataclass(frozen=True)
class WallNodes:
    """Per-target boundary quadrature: node positions, areas (weights), outward normals, the
    name of each node's wall, and the pairs (every target with its own nodes)."""

    y: np.ndarray
    area: np.ndarray
    normal: np.ndarray
    wall: np.ndarray
    pairs: Pairs


@dataclass(frozen=True)
class _Segment:
    """A flat wall piece: point p, unit tangent t, outward normal n, extent [t0, t1] along t
    from p (infinite along a periodic axis)."""

    p: np.ndarray
    t: np.ndarray
    n: np.ndarray
    t0: float
    t1: float
    name: str


def pieces(domain) -> list:
    """The walls of a 2-D domain as flat segments and circles (geometry.Sphere)."""
    if isinstance(domain, Box):
        out = []
        for f in domain.walls:
            other = 1 - f.axis
            p = np.zeros(2)
            p[f.axis] = f.position
            n = np.zeros(2)
            n[f.axis] = f.side
            t = np.zeros(2)
            t[other] = 1.0
            ext = ((-np.inf, np.inf) if domain.periodic[other]
                   else (domain.lo[other], domain.hi[other]))
            out.append(_Segment(p, t, n, ext[0], ext[1], f.name))
        return out
    if isinstance(domain, Polygon):
        out = []
        for w, (a, b) in zip(domain.mirrors().walls, zip(*domain._edges())):
            e = b - a
            length = float(np.linalg.norm(e))
            out.append(_Segment(np.asarray(a, float), e / length, np.asarray(w.outward),
                                0.0, length, w.name))
        return out
    return list(domain.mirrors().walls)      # Ball (2-D) and Annulus: circles


def _vertices(domain) -> np.ndarray:
    """Points where two walls meet (sigma has a kink where the circle passes them)."""
    if isinstance(domain, Polygon):
        return np.asarray(domain.vertices, float)
    if isinstance(domain, Box) and not any(domain.periodic):
        return np.array([[a, b] for a in (domain.lo[0], domain.hi[0])
                         for b in (domain.lo[1], domain.hi[1])])
    return np.zeros((0, 2))


def _knots(kernel, h: float) -> np.ndarray:
    return h * np.arange(1, int(np.ceil(kernel.radius_scale)))


def _panels(lo: np.ndarray, hi: np.ndarray, breaks: np.ndarray, rule) -> tuple:
    """Gauss nodes and weights on [lo, hi] (per row) split at ``breaks`` (rows of candidates,
    clipped into the interval): (nodes (n, P*g), weights (n, P*g))."""
    g, gw = rule
    edges = np.sort(np.concatenate([lo[:, None], np.clip(breaks, lo[:, None], hi[:, None]),
                                    hi[:, None]], axis=1), axis=1)
    a, b = edges[:, :-1], edges[:, 1:]
    t = 0.5 * (b - a)[..., None] * (g + 1.0) + a[..., None]
    w = 0.5 * (b - a)[..., None] * gw
    shape = (len(lo), t.shape[1] * t.shape[2])
    return t.reshape(shape), w.reshape(shape)


def _graded(d: np.ndarray, reach: float) -> np.ndarray:
    """Offsets 0, d, 2d, 4d, ... < reach from the foot (rows padded with reach): the integrand
    W(sqrt(d^2 + t^2)) varies on the scale d near the foot of a target close to the wall, so the
    panels there are graded geometrically (exponential convergence of the Gauss rules)."""
    d = np.maximum(np.abs(d), 1e-12 * reach)
    J = int(np.clip(np.ceil(np.log2(reach / d.min())), 0, 48)) + 1
    steps = d[:, None] * 2.0 ** np.arange(J)[None, :]
    return np.concatenate([np.zeros((len(d), 1)), np.minimum(steps, reach)], axis=1)


def _segment_nodes(seg: _Segment, x: np.ndarray, reach: float, knots: np.ndarray):
    """Nodes on a flat segment for targets x: (target index, t) and weights."""
    d = (seg.p - x) @ seg.n                          # signed distance to the line
    s = (x - seg.p) @ seg.t                          # foot parameter
    half = np.sqrt(np.maximum(reach**2 - d**2, 0.0))
    lo, hi = np.maximum(s - half, seg.t0), np.minimum(s + half, seg.t1)
    live = (np.abs(d) < reach) & (hi > lo)
    idx = np.flatnonzero(live)
    k = np.sqrt(np.maximum(knots[None, :] ** 2 - d[idx, None] ** 2, 0.0))
    grade = _graded(d[idx], reach) if len(idx) else np.zeros((0, 1))
    near = np.concatenate([k, grade], axis=1)
    t, w = _panels(lo[idx], hi[idx], np.concatenate([s[idx, None] - near, s[idx, None] + near],
                                                    1), _G8)
    pos = seg.p + t[..., None] * seg.t
    return idx, pos, w, np.broadcast_to(seg.n, pos.shape)


def _circle_nodes(c: Sphere, x: np.ndarray, reach: float, knots: np.ndarray):
    """Nodes on a circle wall for targets x: angle panels where the circle is within reach."""
    rel = x - np.asarray(c.center)
    rho = np.linalg.norm(rel, axis=1)
    phi = np.arctan2(rel[:, 1], rel[:, 0])
    R0 = c.radius

    def half(r):
        cos = (rho[:, None] ** 2 + R0**2 - r**2) / (2.0 * rho[:, None] * R0)
        return np.arccos(np.clip(cos, -1.0, 1.0))

    top = half(np.array([reach]))[:, 0]
    live = (top > 0) & (np.abs(rho - R0) < reach)
    idx = np.flatnonzero(live)
    k = half(knots)[idx] if len(knots) else np.zeros((len(idx), 0))
    grade = _graded(np.abs(rho - R0)[idx] / R0, np.pi) if len(idx) else np.zeros((0, 1))
    k = np.concatenate([k, grade], axis=1)
    lo, hi = phi[idx] - top[idx], phi[idx] + top[idx]
    theta, w = _panels(lo, hi, np.concatenate([phi[idx, None] - k, phi[idx, None] + k], 1), _G8)
    e = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return idx, np.asarray(c.center) + R0 * e, w * R0, c.sign * e


def _plane_nodes(face, x: np.ndarray, reach: float, knots: np.ndarray):
    """Nodes on an infinite wall plane of a 3-D slab for targets x: (target index, positions
    (m, P, 3), areas (m, P)), polar around each target's foot (module docstring)."""
    d = face.distance(x)
    idx = np.flatnonzero(d < reach)
    d = d[idx]
    top = np.sqrt(reach**2 - d**2)
    k = np.sqrt(np.maximum(knots[None, :] ** 2 - d[:, None] ** 2, 0.0))
    grade = _graded(d, reach) if len(idx) else np.zeros((0, 1))
    rho, w = _panels(np.zeros(len(idx)), top, np.concatenate([k, grade], axis=1), _G8)
    theta = 2.0 * np.pi * (np.arange(_ANGLES) + 0.5) / _ANGLES
    a, b = [k for k in range(3) if k != face.axis]
    pos = np.repeat(face.foot(x[idx])[:, None, None, :], _ANGLES, axis=2)
    pos = np.repeat(pos, rho.shape[1], axis=1)
    pos[..., a] += rho[..., None] * np.cos(theta)
    pos[..., b] += rho[..., None] * np.sin(theta)
    area = np.repeat((w * rho)[..., None] * (2.0 * np.pi / _ANGLES), _ANGLES, axis=2)
    shape = (len(idx), rho.shape[1] * _ANGLES)
    return idx, pos.reshape(shape + (3,)), area.reshape(shape)


_EDGE_PHI = np.array([np.pi, 0.0, 1.5 * np.pi, 0.5 * np.pi])   # a face's -a, +a, -b, +b edges


def _wrap(angle: np.ndarray) -> np.ndarray:
    """The angle brought into [-pi, pi)."""
    return np.mod(angle + np.pi, 2.0 * np.pi) - np.pi


def _face_edges(domain, face, foot: np.ndarray) -> np.ndarray:
    """Distances (n, 4) from feet on a 3-D face to its edges across its in-plane axes a < b
    (-a, +a, -b, +b; inf along a periodic axis)."""
    out = []
    for k in (k for k in range(3) if k != face.axis):
        walled = not domain.periodic[k]
        out += [foot[:, k] - domain.lo[k] if walled else np.full(len(foot), np.inf),
                domain.hi[k] - foot[:, k] if walled else np.full(len(foot), np.inf)]
    return np.stack(out, axis=1)


def _clipped_plane_nodes(face, foot: np.ndarray, d: np.ndarray, edges: np.ndarray,
                         reach: float, knots: np.ndarray):
    """Nodes on a face cut by edges around feet ``foot`` (m, 3) of targets at distances ``d``
    from its plane: (positions (m, N, 3), areas (m, N)), polar around each foot with the angle
    split where the support's circle, or a knot's, meets an edge and at the corners'
    directions, the radius up to the nearer of the circle and the edge (module docstring)."""
    m = len(d)
    top = np.sqrt(reach**2 - d**2)
    k = np.sqrt(np.maximum(knots[None, :] ** 2 - d[:, None] ** 2, 0.0))
    circles = np.concatenate([k, top[:, None]], axis=1)[:, None, :]        # (m, 1, K + 1)
    half = np.arccos(np.clip(edges[..., None] / np.maximum(circles, 1e-300), -1.0, 1.0))
    meets = np.where((edges[..., None] < circles)[..., None],
                     _EDGE_PHI[None, :, None, None] + np.array([-1.0, 1.0]) * half[..., None],
                     np.nan)
    corners = []
    for ia, sa in ((0, -1.0), (1, 1.0)):
        for ib, sb in ((2, -1.0), (3, 1.0)):
            ca, cb = sa * edges[:, ia], sb * edges[:, ib]
            ok = np.isfinite(ca) & np.isfinite(cb) & (np.hypot(ca, cb) < top)
            corners.append(np.where(ok, np.arctan2(np.where(ok, cb, 0.0),
                                                   np.where(ok, ca, 1.0)), np.nan))
    breaks = np.mod(np.concatenate([meets.reshape(m, -1), np.stack(corners, axis=1)], axis=1),
                    2.0 * np.pi)
    cuts = np.sort(np.concatenate([np.zeros((m, 1)), np.where(np.isnan(breaks), 2.0 * np.pi,
                                                              breaks),
                                   np.full((m, 1), 2.0 * np.pi)], axis=1), axis=1)
    lo, hi = cuts[:, :-1], cuts[:, 1:]                                     # angular panels
    # the wall bounding each panel along its rays: the circle, or an edge, which the panel is
    # then integrated along: theta = phi + atan(t / e), d theta = e dt / (e^2 + t^2), smooth
    # where e / cos(theta - phi) has a pole just beyond the panel
    cos = np.cos(0.5 * (lo + hi)[..., None] - _EDGE_PHI)
    with np.errstate(divide="ignore", invalid="ignore"):
        ray = np.where(cos > 0.0, edges[:, None, :] / cos, np.inf)
    side = np.argmin(ray, axis=-1)
    on_edge = np.take_along_axis(ray, side[..., None], -1)[..., 0] < top[:, None]
    phi = _EDGE_PHI[side]
    e = np.where(on_edge, np.take_along_axis(edges[:, None, :].repeat(lo.shape[1], 1),
                                             side[..., None], -1)[..., 0], 1.0)
    g, gw = _G8
    u = 0.5 * (g + 1.0)
    t_lo = np.where(on_edge, e * np.tan(_wrap(lo - phi)), lo)
    t_hi = np.where(on_edge, e * np.tan(_wrap(hi - phi)), hi)
    t = t_lo[..., None] + (t_hi - t_lo)[..., None] * u
    wt = 0.5 * (t_hi - t_lo)[..., None] * gw
    theta = np.where(on_edge[..., None], phi[..., None] + np.arctan2(t, e[..., None]), t)
    wt = np.where(on_edge[..., None], wt * e[..., None] / (e[..., None] ** 2 + t**2), wt)
    theta, wt = theta.reshape(m, -1), wt.reshape(m, -1)
    cos = np.cos(theta[..., None] - _EDGE_PHI)
    with np.errstate(divide="ignore", invalid="ignore"):
        ray = np.where(cos > 0.0, edges[:, None, :] / cos, np.inf).min(axis=-1)
    end = np.minimum(top[:, None], ray)                                    # (m, T)
    grade = _graded(d, reach) if m else np.zeros((0, 1))
    T = theta.shape[1]
    rho, w = _panels(np.zeros(m * T), end.ravel(),
                     np.repeat(np.concatenate([k, grade], axis=1), T, axis=0), _G8)
    rho, w = rho.reshape(m, T, -1), w.reshape(m, T, -1)
    a, b = [k for k in range(3) if k != face.axis]
    pos = np.repeat(np.repeat(foot[:, None, None, :], T, axis=1), rho.shape[2], axis=2)
    pos[..., a] += rho * np.cos(theta)[..., None]
    pos[..., b] += rho * np.sin(theta)[..., None]
    area = w * rho * wt[..., None]
    return pos.reshape(m, -1, 3), area.reshape(m, -1)


def _face_nodes(domain, face, x: np.ndarray, reach: float, knots: np.ndarray):
    """Nodes on one wall face of a 3-D box for targets x: (target of each node, positions
    (N, 3), areas (N,)). Targets whose disc stays inside the face get the plane's polar rule
    (``_plane_nodes``), the others the clipped one."""
    d = face.distance(x)
    near = np.flatnonzero(d < reach)
    foot = face.foot(x[near])
    edges = _face_edges(domain, face, foot)
    cut = (edges < np.sqrt(reach**2 - d[near] ** 2)[:, None]).any(axis=1)
    free = near[~cut]
    idx, pos, w = _plane_nodes(face, x[free], reach, knots)
    rows, ys, area = [np.repeat(free[idx], pos.shape[1])], [pos.reshape(-1, 3)], [w.ravel()]
    if cut.any():
        clip = near[cut]
        cpos, cw = _clipped_plane_nodes(face, foot[cut], d[clip], edges[cut], reach, knots)
        keep = cw > 0
        rows.append(np.repeat(clip, keep.sum(axis=1)))
        ys.append(cpos[keep])
        area.append(cw[keep])
    return np.concatenate(rows), np.concatenate(ys), np.concatenate(area)


def nodes_per_target(dim: int, kernel, h: float, nearest: float, edges: int = 0) -> int:
    """The most nodes ``wall_nodes`` gives one target on one wall piece (an upper bound, for
    the memory estimate), when no target is closer to a wall than ``nearest``: 1 in 1-D; 8 Gauss
    points on each panel between the breaks -- the knots and the graded offsets (``_graded``),
    on both sides of the foot in 2-D -- times ``_ANGLES`` around the foot in 3-D, or, on a face
    whose ``edges`` edges (at most 4) are within the support, 8 on each angular panel: two per
    edge and circle (the knots' and the support's) and one per corner between them."""
    if dim == 1:
        return 1
    reach = kernel.support(h)
    grades = int(np.clip(np.ceil(np.log2(reach / max(nearest, 1e-12 * reach))), 0, 48)) + 2
    breaks = len(_knots(kernel, h)) + grades
    g = len(_G8[0])
    if dim == 2:
        return g * (2 * breaks + 1)
    corners = {0: 0, 1: 0, 2: 1, 3: 2, 4: 4}[edges]
    angles = g * (2 * edges * (len(_knots(kernel, h)) + 1) + corners + 1) if edges else _ANGLES
    return g * (breaks + 1) * angles


def wall_nodes(domain, x: np.ndarray, kernel, h: float) -> WallNodes:
    """The per-target boundary quadrature of the targets ``x`` (module docstring)."""
    dim = x.shape[1]
    reach = kernel.support(h)
    if dim == 1:
        walls = [(f.position, float(f.side), f.name) for f in domain.walls]
        rows, ys, normals, names = [], [], [], []
        for pos, side, name in walls:
            idx = np.flatnonzero(np.abs(x[:, 0] - pos) < reach)
            rows.append(idx)
            ys.append(np.full((len(idx), 1), pos))
            normals.append(np.full((len(idx), 1), side))
            names.append(np.full(len(idx), name, dtype=object))
        area = [np.ones(len(r)) for r in rows]
    elif dim == 2:
        knots = _knots(kernel, h)
        rows, ys, area, normals, names = [], [], [], [], []
        for piece in pieces(domain):
            make = _segment_nodes if isinstance(piece, _Segment) else _circle_nodes
            idx, pos, w, nrm = make(piece, x, reach, knots)
            keep = w > 0
            counts = keep.sum(axis=1)
            rows.append(np.repeat(idx, counts))
            ys.append(pos[keep])
            area.append(w[keep])
            normals.append(nrm[keep])
            names.append(np.full(int(counts.sum()), piece.name, dtype=object))
    elif isinstance(domain, Box):
        knots = _knots(kernel, h)
        rows, ys, area, normals, names = [], [], [], [], []
        for face in domain.walls:
            r, pos, w = _face_nodes(domain, face, x, reach, knots)
            rows.append(r)
            ys.append(pos)
            area.append(w)
            normals.append(face.normal(w.size, 3))
            names.append(np.full(w.size, face.name, dtype=object))
    else:
        raise NotImplementedError("boundary quadrature on 3-D walls is built for boxes only")
    rows = np.concatenate(rows).astype(np.int64)
    order = np.argsort(rows, kind="stable")
    y = np.concatenate(ys)[order]
    counts = np.bincount(rows, minlength=len(x))
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    pairs = Pairs(indptr, np.arange(len(y), dtype=INDEX), len(y))
    return WallNodes(y, np.concatenate(area)[order], np.concatenate(normals)[order],
                     np.concatenate(names)[order], pairs)


def _mass_1d(kernel, s: np.ndarray, h: float) -> np.ndarray:
    """int_0^s W_h (1-D), s >= 0, by 8-point Gauss on the pieces between knots."""
    edges = np.concatenate([[0.0], _knots(kernel, h)])
    out = np.zeros(len(s))
    g, gw = _G8
    for a, b in zip(edges, np.append(edges[1:], kernel.support(h))):
        top = np.clip(s, a, b)
        t = a + 0.5 * (top - a)[:, None] * (g + 1.0)
        out += (0.5 * (top - a)[:, None] * gw * kernel.value(t, h, 1)).sum(axis=1)
    return out


def _inside(domain, pts: np.ndarray) -> np.ndarray:
    """Inside the domain, a periodic axis counting as unbounded (the arcs' midpoints tested here
    are never on a wall, so a polygon needs only the even-odd rule)."""
    if isinstance(domain, Box):
        walled = ~np.asarray(domain.periodic)
        lo, hi = np.asarray(domain.lo)[walled], np.asarray(domain.hi)[walled]
        q = pts[..., walled]
        return np.all((q >= lo) & (q <= hi), axis=-1)
    test = domain.interior if isinstance(domain, Polygon) else domain.contains
    return test(pts.reshape(-1, 2)).reshape(pts.shape[:-1])


def _sigma(domain, walls: list, x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Fraction of the circle of radius r (n, m) around x (n, 2) inside the domain."""
    angles = []
    for w in walls:
        if isinstance(w, _Segment):
            d = ((w.p - x) @ w.n)[:, None]
            cos = d / r
            base = np.arctan2(w.n[1], w.n[0])
        else:
            rel = x - np.asarray(w.center)
            rho = np.linalg.norm(rel, axis=1)[:, None]
            cos = (w.radius**2 - rho**2 - r**2) / (2.0 * rho * r)
            base = np.arctan2(rel[:, 1], rel[:, 0])[:, None] + 0.0 * r
        ok = np.abs(cos) <= 1.0
        a = np.arccos(np.clip(cos, -1.0, 1.0))
        for s in (-1.0, 1.0):
            angles.append(np.where(ok, base + s * a, np.nan))
    theta = np.sort(np.mod(np.stack(angles, axis=-1), 2 * np.pi), axis=-1)   # nan last
    theta = np.where(np.isnan(theta), 2 * np.pi, theta)
    edges = np.concatenate([np.zeros(r.shape + (1,)), theta, np.full(r.shape + (1,), 2 * np.pi)],
                           axis=-1)
    mid = 0.5 * (edges[..., 1:] + edges[..., :-1])
    pts = x[:, None, None, :] + r[..., None, None] * np.stack([np.cos(mid), np.sin(mid)], -1)
    inside = _inside(domain, pts)
    return np.sum(inside * (edges[..., 1:] - edges[..., :-1]), axis=-1) / (2 * np.pi)


def exact_gamma(domain, x: np.ndarray, kernel, h: float) -> np.ndarray:
    """gamma(x) = int_Omega W_h(x - y) dy at the targets (module docstring); 1-D, 2-D, 3-D boxes."""
    reach = kernel.support(h)
    gamma = np.ones(len(x))
    near = domain.wall_distance(x) < reach
    if not near.any():
        return gamma
    xs = x[near]
    if x.shape[1] == 1:
        def H(t):
            return 0.5 + np.sign(t) * _mass_1d(kernel, np.minimum(np.abs(t), reach), h)
        gamma[near] = H(xs[:, 0] - domain.lo[0]) - H(xs[:, 0] - domain.hi[0])
        return gamma
    if x.shape[1] == 3 and slab(domain.periodic):
        gamma[near] = _gamma_slab(domain, xs, kernel, h, reach)
        return gamma
    if x.shape[1] == 3 and isinstance(domain, Box):
        out = np.empty(len(xs))
        for chunk in np.array_split(np.arange(len(xs)), max(1, len(xs) // 1024)):
            out[chunk] = _gamma_box(domain, xs[chunk], kernel, h, reach)
        gamma[near] = out
        return gamma
    if x.shape[1] != 2:
        raise NotImplementedError("the exact Shepard factor is built in 1-D, 2-D and 3-D boxes")
    order = np.lexsort((xs[:, 1] // reach, xs[:, 0] // reach))   # nearby targets together
    out = np.empty(len(xs))
    for chunk in np.array_split(order, max(1, len(xs) // 256)):
        out[chunk] = _gamma_2d(domain, xs[chunk], kernel, h, reach)
    gamma[near] = out
    return gamma


def _gamma_slab(domain, xs: np.ndarray, kernel, h: float, reach: float) -> np.ndarray:
    """gamma at targets ``xs`` of a 3-D slab: the sphere-cap fractions (module docstring)."""
    dist = np.stack([f.distance(xs) for f in domain.walls], axis=1)       # (n, 2)
    knots = np.broadcast_to(_knots(kernel, h), (len(xs), len(_knots(kernel, h))))
    r, dr = _panels(np.zeros(len(xs)), np.full(len(xs), reach),
                    np.concatenate([knots, dist], axis=1), _G16)
    cut = np.minimum(dist[:, None, :] / np.maximum(r[..., None], 1e-300), 1.0)
    sigma = 1.0 - np.sum(0.5 * (1.0 - cut), axis=-1)
    return np.sum(kernel.value(r, h, 3) * 4.0 * np.pi * r**2 * sigma * dr, axis=1)


def _mapped_radii(breaks: list, n: int, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(r, dr) (n, P*16) of the r-integral over [0, reach] split at ``breaks`` (a list of (n, k)
    arrays): 16 Gauss points on each panel [a, b] mapped by r = a + (b - a)(1 - cos pi t)/2,
    which makes a square-root end of the integrand smooth."""
    g, gw = _G16
    t = 0.5 * (g + 1.0)
    edges = np.sort(np.clip(np.concatenate([np.zeros((n, 1)), *breaks, np.full((n, 1), reach)],
                                           axis=1), 0, reach), axis=1)
    a, b = edges[:, :-1, None], edges[:, 1:, None]
    r = a + (b - a) * 0.5 * (1.0 - np.cos(np.pi * t))
    dr = (b - a) * 0.5 * np.pi * np.sin(np.pi * t) * 0.5 * gw
    return r.reshape(n, -1), dr.reshape(n, -1)


def _beyond(r: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray | None) -> np.ndarray:
    """The fraction of the sphere of radius r (n, R) beyond two orthogonal planes at distances
    a, b (n, 1) from its centre, c2, and with c beyond a third orthogonal one too, c3 (module
    docstring)."""
    Z = np.sqrt(np.maximum(r**2 - a**2 - b**2, 0.0))
    z0 = np.zeros_like(Z) if c is None else np.minimum(c, Z)
    g, gw = _G16
    t = 0.5 * (g + 1.0)
    z = z0[..., None] + (Z - z0)[..., None] * 0.5 * (1.0 - np.cos(np.pi * t))
    dz = (Z - z0)[..., None] * 0.5 * np.pi * np.sin(np.pi * t) * 0.5 * gw
    rho = np.sqrt(np.maximum(r[..., None] ** 2 - z**2, 1e-300))
    phi = (np.arccos(np.clip(a[..., None] / rho, -1.0, 1.0))
           - np.arcsin(np.clip(b[..., None] / rho, -1.0, 1.0)))
    both = 1.0 if c is not None else 2.0               # c2: |z| < Z, twice the half 0 < z < Z
    return both * np.sum(np.maximum(phi, 0.0) * dz, axis=-1) / (4.0 * np.pi
                                                                 * np.maximum(r, 1e-300))


def _gamma_box(domain, xs: np.ndarray, kernel, h: float, reach: float) -> np.ndarray:
    """gamma at targets ``xs`` of a 3-D box walled on any axes: sigma by inclusion-exclusion
    over the walls (module docstring)."""
    walls = domain.walls
    dist = np.stack([f.distance(xs) for f in walls], axis=1)               # (n, W)
    axis = [f.axis for f in walls]
    n_w = len(walls)
    pairs = [(i, j) for i in range(n_w) for j in range(i + 1, n_w) if axis[i] != axis[j]]
    triples = [(i, j, k) for i, j in pairs for k in range(j + 1, n_w)
               if axis[k] not in (axis[i], axis[j])]
    breaks = [np.broadcast_to(_knots(kernel, h), (len(xs), len(_knots(kernel, h)))), dist]
    breaks += [np.hypot(dist[:, i], dist[:, j])[:, None] for i, j in pairs]
    breaks += [np.sqrt(dist[:, i]**2 + dist[:, j]**2 + dist[:, k]**2)[:, None]
               for i, j, k in triples]
    r, dr = _mapped_radii(breaks, len(xs), reach)
    cut = np.minimum(dist[:, None, :] / np.maximum(r[..., None], 1e-300), 1.0)
    sigma = 1.0 - np.sum(0.5 * (1.0 - cut), axis=-1)
    for i, j in pairs:
        sigma += _beyond(r, dist[:, i:i + 1], dist[:, j:j + 1], None)
    for i, j, k in triples:
        sigma -= _beyond(r, dist[:, i:i + 1], dist[:, j:j + 1], dist[:, k:k + 1])
    return np.sum(kernel.value(r, h, 3) * 4.0 * np.pi * r**2 * sigma * dr, axis=1)


def _gamma_2d(domain, xs: np.ndarray, kernel, h: float, reach: float) -> np.ndarray:
    """gamma at nearby targets ``xs``: only the walls and corners within reach of one of them
    enter sigma and the breaks of the r-integral."""
    walls = [w for w in pieces(domain) if _reach(w, xs) < reach]
    knots = _knots(kernel, h)
    breaks = [np.broadcast_to(knots, (len(xs), len(knots)))]
    for w in walls:
        if isinstance(w, _Segment):
            breaks.append(np.abs((w.p - xs) @ w.n)[:, None])
        else:
            rho = np.linalg.norm(xs - np.asarray(w.center), axis=1)
            breaks += [np.abs(rho - w.radius)[:, None], (rho + w.radius)[:, None]]
    vertices = _vertices(domain)
    if len(vertices):
        dist = np.linalg.norm(xs[:, None, :] - vertices[None], axis=2)
        breaks.append(dist[:, dist.min(axis=0) < reach])
    r, dr = _mapped_radii(breaks, len(xs), reach)
    sigma = _sigma(domain, walls, xs, np.maximum(r, 1e-300))
    return np.sum(kernel.value(r, h, 2) * 2 * np.pi * r * sigma * dr, axis=1)


def _reach(w, xs: np.ndarray) -> float:
    """The smallest distance from the targets to a wall piece (a lower bound for a segment)."""
    if isinstance(w, _Segment):
        s = np.clip((xs - w.p) @ w.t, w.t0, w.t1)
        return float(np.min(np.linalg.norm(xs - (w.p + s[:, None] * w.t), axis=1)))
    return float(np.min(np.abs(np.linalg.norm(xs - np.asarray(w.center), axis=1) - w.radius)))
