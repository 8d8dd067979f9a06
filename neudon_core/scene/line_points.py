"""Points on the 3D lines of a Manhattan capture (wall junctions, corners, edges), from the photos' segments.

Why: a plain room has almost no feature points (SIFT finds them on the furniture only), so Geo-NeuS's
sparse-point SDF loss has nothing to hold its walls and ceiling with, and the colour field can paint a
wall's top band with the ceiling's colour instead of moving the ceiling. The junctions between the planes are
lines that every photo shows. A line along a Manhattan axis a projects onto the plane normal to a as a single
point, and each segment that sees it as a half-line from its camera's centre; where half-lines from several
cameras meet is a 3D line. Its extent along a comes from the segments' end rays; points sampled on it are
surface points.

Limit: segments are matched by geometry alone (where half-lines meet), so repeated parallel structure
(shelves, boards, blinds, picture frames) makes ghost lines where half-lines of different edges cross; on a
textured capture most lines are ghosts (examples/design-notes.md). Matching segments by their appearance
would be the next step; until then this is for plain rooms (`loss.points_from=lines`, off by default).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .vanishing import INLIER, Segments, plane_basis

CELL = 0.005  # vote grid (normalised units)
REACH = 4.0  # how far a half-line votes (normalised units)
MIN_VIEWS = 8  # distinct cameras that must see a line, and at least VIEW_SHARE of the views used: crossings of
VIEW_SHARE = 0.12  # half-lines of different lines (ghosts) gather fewer views than a junction does
MIN_SHARE = 0.5  # ... and at least this share of the cameras that have most of it in view
FIT_TOL = 0.006  # a half-line belongs to a line when it passes this close (normalised units)
MAX_RMS = 0.003  # the refined line's residual over its half-lines
STEP = 0.01  # spacing of the points along a line
MERGE = 0.03  # parallel lines closer than this are one edge seen twice (a blurred junction gives two segments)
MIN_ANGLE_DEG = 5.0  # half-lines of one line from directions closer than this do not fix it (no parallax)


@dataclass(frozen=True)
class Line3D:
    axis: int
    point: np.ndarray  # (3,) a point of the line (normalised frame)
    direction: np.ndarray  # (3,) its Manhattan axis
    extent: tuple[float, float]  # along direction, from point
    views: int


def _refine(c2: np.ndarray, n2: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares 2D point of the half-lines' supporting lines near p; (point, distances)."""
    a = (n2[:, :, None] * n2[:, None, :]).sum(0)
    b = (n2 * (n2 * c2).sum(1, keepdims=True)).sum(0)
    if np.linalg.cond(a) > 1e6:
        return p, np.full(len(c2), np.inf)
    q = np.linalg.solve(a, b)
    return q, np.abs(((q - c2) * n2).sum(1))


def axis_lines(segs: list[Segments], axes: np.ndarray, to_norm, j: int, box: float = 1.0,
               looks=None) -> list[Line3D]:
    """The 3D lines along axis j: votes of the half-lines on a grid normal to it, peaks refined."""
    import cv2

    min_views = max(MIN_VIEWS, int(np.ceil(VIEW_SHARE * len(segs))))
    a = axes[:, j]
    u, w = plane_basis(a)
    cams, c2s, e2s, n2s, ends = [], [], [], [], []
    for ci, s in enumerate(segs):
        if not len(s.m):
            continue
        sel = np.abs(s.m @ a) < INLIER
        if not sel.any():
            continue
        c = to_norm(s.center[None])[0]
        dm = s.d1[sel] + s.d2[sel]
        e = np.c_[dm @ u, dm @ w]
        ne = np.linalg.norm(e, axis=1)
        ok = ne > 0.3 * np.linalg.norm(dm, axis=1)  # rays nearly along the axis fix no 2D direction
        e = e[ok] / ne[ok, None]
        cams.append(np.full(len(e), ci))
        c2s.append(np.tile([c @ u, c @ w], (len(e), 1)))
        e2s.append(e)
        n2s.append(np.c_[-e[:, 1], e[:, 0]])
        ends.append((np.repeat(c[None], len(e), 0), s.d1[sel][ok], s.d2[sel][ok]))
    if not cams:
        return []
    cam, c2, e2, n2 = np.concatenate(cams), np.concatenate(c2s), np.concatenate(e2s), np.concatenate(n2s)
    cc = np.concatenate([x[0] for x in ends])
    d1, d2 = np.concatenate([x[1] for x in ends]), np.concatenate([x[2] for x in ends])
    half = box * 1.25
    n = int(np.ceil(2 * half / CELL))
    t = np.arange(0.02, REACH, CELL * 0.5)
    votes = np.zeros((n, n), np.float32)
    for ci in np.unique(cam):  # one vote per camera and cell
        k = np.flatnonzero(cam == ci)
        p = c2[k, None, :] + t[None, :, None] * e2[k, None, :]
        ij = np.floor((p + half) / CELL).astype(int).reshape(-1, 2)
        inside = (ij >= 0).all(1) & (ij < n).all(1)
        cells = np.unique(ij[inside, 0] * n + ij[inside, 1])
        np.add.at(votes.reshape(-1), cells, 1.0)
    votes = cv2.blur(votes, (3, 3)) * 9.0 / 3.0  # a line's half-lines cross within a cell or two
    peak = (votes >= min_views) & (votes == cv2.dilate(votes, np.ones((5, 5), np.uint8)))
    out: list[Line3D] = []
    for i0, j0 in zip(*np.nonzero(peak)):
        p = (np.array([i0, j0]) + 0.5) * CELL - half
        for tol in (2 * FIT_TOL, FIT_TOL):
            dist = np.abs(((p - c2) * n2).sum(1))
            fwd = ((p - c2) * e2).sum(1) > 0.02
            inl = np.flatnonzero((dist < tol) & fwd)
            if len(np.unique(cam[inl])) < min_views:
                break
            p, res = _refine(c2[inl], n2[inl], p)
        else:
            if len(np.unique(cam[inl])) < min_views or np.sqrt(np.mean(res ** 2)) > MAX_RMS:
                continue
            ang = np.degrees(np.arccos(np.clip(e2[inl] @ e2[inl].T, -1, 1)).max())
            if ang < MIN_ANGLE_DEG or np.abs(p).max() > box:
                continue
            origin = p[0] * u + p[1] * w
            o = cc[inl] - origin  # where each end ray passes the line: its coordinate along a
            s_all = [_along(o, d1[inl], a), _along(o, d2[inl], a)]
            lo, hi = np.minimum(*s_all), np.maximum(*s_all)
            grid = np.arange(lo.min(), hi.max() + STEP, STEP)
            cover = np.array([len(np.unique(cam[inl][(lo <= g) & (hi >= g)])) for g in grid])
            seen = grid[cover >= 2]
            if not len(seen):
                continue
            views = int(len(np.unique(cam[inl])))
            along = origin + np.linspace(seen.min(), seen.max(), 11)[:, None] * a
            if looks is not None and views < MIN_SHARE * max(1, int(looks(along))):
                continue
            out.append(Line3D(j, origin, a, (float(seen.min()), float(seen.max())), views))
    keep: list[Line3D] = []
    for ln in sorted(out, key=lambda x: -x.views):  # the best-seen of each group of near-parallel copies
        if not any(np.linalg.norm(np.cross(k.point - ln.point, a)) < MERGE and
                   min(k.extent[1], ln.extent[1]) > max(k.extent[0], ln.extent[0]) for k in keep):
            keep.append(ln)
    return keep


def _along(o: np.ndarray, d: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Coordinate along the line {s a} (through the origin) of its closest approach to the rays o + l d."""
    b = d @ a
    oa, od = o @ a, (o * d).sum(1)
    den = (1.0 - b ** 2).clip(1e-9)
    return (oa - b * od) / den


def line_points(segs: list[Segments], axes: np.ndarray, to_norm, box: float = 1.0,
                looks=None) -> tuple[np.ndarray, list[Line3D]]:
    """Points (normalised frame) every STEP along the supported part of each 3D line, and the lines.
    `looks(x)`: how many of the cameras have x in view (for the ghost test)."""
    lines = [ln for j in range(3) for ln in axis_lines(segs, axes, to_norm, j, box, looks)]
    pts = [ln.point + s * ln.direction for ln in lines
           for s in np.arange(ln.extent[0], ln.extent[1] + 1e-9, STEP)]
    p = np.asarray(pts, np.float64).reshape(-1, 3)
    return p[np.all(np.abs(p) <= box, axis=1)], lines


def scene_lines(scene, frames):
    """(Manhattan frame or None, normalised points on the photos' 3D lines, the lines) of a scene."""
    from .vanishing import line_frame, view_segments

    segs = view_segments(scene.root, frames, max_views=len(frames))
    up = -np.array([f.camera.c2w[:3, 1] for f in frames]).mean(0)
    lf = line_frame(scene.root, frames, up, segs=segs)
    if lf is None:
        return None, np.zeros((0, 3)), []
    cams = [f.camera for f in frames]
    nz = scene.normalization

    def looks(x: np.ndarray) -> int:
        """Cameras that have most of the points x (a line's samples) in view."""
        xw = nz.to_world(x)
        n = 0
        for c in cams:
            uv, z = c.project(xw)
            inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < c.width) & (uv[:, 1] >= 0) & (uv[:, 1] < c.height)
            n += int(inside.mean() > 0.5)
        return n

    p, lines = line_points(segs, lf.axes, nz.to_normalized, looks=looks)
    return lf, p, lines


def scene_line_points(scene, frames) -> tuple[np.ndarray, str]:
    """World-unit points on the photos' 3D lines of a scene, and a line saying where they came from."""
    lf, p, lines = scene_lines(scene, frames)
    if lf is None:
        return np.zeros((0, 3)), "the photos' lines do not fix a Manhattan frame: no line points"
    return scene.normalization.to_world(p), f"{len(p):,} points on {len(lines)} 3D lines of the photos (along the Manhattan axes)"
