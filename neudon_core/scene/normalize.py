"""Scene normalisation: where the region of interest is, and the similarity that maps it into the unit volume.

Objects and outdoor foregrounds go into the unit sphere, indoor rooms into the [-1, 1]^3 box (METHOD.md,
"Coordinates"). Sources differ in what they give us (sparse points, masks, only cameras), so each estimate
falls back gracefully: points > camera frusta.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError
from .model import KINDS, Camera, Normalization


@dataclass
class NormalizeConfig:
    margin: float = 1.1  # the region's radius / half-extent is grown by this before mapping to unit size
    object_percentile: float = 97.0  # robust extent of the sparse points around the focus (objects)
    outdoor_percentile: float = 90.0  # foreground extent for outdoor scenes (background stays outside)
    indoor_percentile: float = 0.5  # per-axis robust bounding box: [p, 100 - p] percentiles (icl_livingroom1:
    # 98.1 % of the reference scan inside the box from triangulated points at 0.5, 97.6 % at 1)
    min_points: int = 20  # fewer usable sparse points than this -> estimate from the camera frusta
    central_frac: float = 0.3  # objects: a point is "central" in a view within this share of the image size of its centre
    central_share: float = 0.5  # objects: keep points central in at least this share of the best point's views
    camera_clearance: float = 0.8  # objects: the sphere's radius is at most this share of the nearest camera's distance
    frame_roi: bool = True  # unmasked objects in a real surrounding: the sphere holds the photos' frame at its depth


def optical_axes(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (N,3) and unit viewing directions (N,3): the +z axis in OpenCV convention."""
    c2w = np.stack([np.asarray(c.c2w, dtype=np.float64) for c in cameras])
    d = c2w[:, :3, 2]
    return c2w[:, :3, 3], d / np.linalg.norm(d, axis=1, keepdims=True)


def rays_focus(centers: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point closest to all lines (o_i + t d_i): the point an orbit of cameras looks at.

    Solves sum_i (I - d_i d_i^T) x = sum_i (I - d_i d_i^T) o_i. Nearly parallel axes (forward-facing captures)
    make this ill-posed, so a tiny pull toward the camera centroid keeps it finite there.
    """
    P = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    A = P.sum(0)
    b = np.einsum("nij,nj->i", P, centers)
    lam = 1e-6 * np.trace(A)
    return np.linalg.solve(A + lam * np.eye(3), b + lam * centers.mean(0))


def _half_fov(c: Camera) -> float:
    """Half the smaller field of view: a sphere inside it is seen entirely by the camera."""
    return float(min(np.arctan2(c.width / 2.0, c.fx), np.arctan2(c.height / 2.0, c.fy)))


def frustum_radius(cameras: Sequence[Camera], center: np.ndarray) -> float:
    """Largest sphere around `center` that every camera sees whole (when it looks at the centre)."""
    r = [np.linalg.norm(c.center - center) * np.sin(_half_fov(c)) for c in cameras]
    return float(np.min(r))


def _inv(r: float) -> float:
    if not (np.isfinite(r) and r > 1e-12):
        raise InputError(
            "cannot find the object: the cameras' optical axes do not converge (a forward-facing capture?);"
            " try --kind indoor"
        )
    return 1.0 / r


def _orbit_normalization(cameras: Sequence[Camera], points: np.ndarray | None, cfg: NormalizeConfig,
                         nearer_than: str, percentile: float) -> Normalization:
    """Centre: focus of the optical axes. Radius: a percentile of the distances of the sparse points that lie
    nearer to it than the cameras (`nearer_than`: "nearest" or "median" camera distance); the frustum
    radius when there are too few such points."""
    o, d = optical_axes(cameras)
    center = rays_focus(o, d)
    cam_dist = np.linalg.norm(o - center, axis=1)
    limit = cam_dist.min() if nearer_than == "nearest" else np.median(cam_dist)
    radius = None
    if points is not None and len(points):
        dist = np.linalg.norm(np.asarray(points, dtype=np.float64) - center, axis=1)
        near = dist[dist < limit]
        if near.size >= cfg.min_points:
            radius = float(np.percentile(near, percentile))
    if radius is None or radius <= 0:
        radius = frustum_radius(cameras, center)
    return Normalization(center=center, scale=_inv(radius * cfg.margin))


def central_points(cameras: Sequence[Camera], points: np.ndarray, cfg: NormalizeConfig) -> np.ndarray:
    """The sparse points most views have near their image centre: what the capture is of.

    Why not the optical axes' focus alone: in a capture that faces one way (a wall-mounted object, a statue
    against a building) the axes meet behind the object, at or beyond the wall, and a sphere around that
    point reaches past the nearest cameras (SfM on `fox`: the nearest camera at 0.97 of the radius).
    """
    p = np.asarray(points, dtype=np.float64)
    count = np.zeros(len(p))
    for c in cameras:
        uv, z = c.project(p)
        count += (z > 0) & (np.abs(uv[:, 0] - c.cx) < cfg.central_frac * c.width) & \
                 (np.abs(uv[:, 1] - c.cy) < cfg.central_frac * c.height)
    return p[count >= cfg.central_share * count.max()] if count.max() > 0 else p[:0]


def normalize_object(cameras: Sequence[Camera], points: np.ndarray | None, cfg: NormalizeConfig) -> Normalization:
    """The object the cameras look at into the unit sphere, every camera outside it.

    With sparse points: centre = median of the points most views see near their image centre, radius = a
    percentile of their distances (times the margin); without: the optical axes' focus and the frustum
    radius. Either way the radius stays below `camera_clearance` x the nearest camera's distance: a camera
    inside the sphere starts its rays inside the region the SDF must fill, and the fit paints the view there.
    """
    center = radius = None
    if points is not None and len(points) >= cfg.min_points:
        near = central_points(cameras, points, cfg)
        if len(near) >= cfg.min_points:
            center = np.median(near, axis=0)
            radius = float(np.percentile(np.linalg.norm(near - center, axis=1), cfg.object_percentile)) * cfg.margin
    if center is None or not radius or radius <= 0:
        n = _orbit_normalization(cameras, points, cfg, "nearest", cfg.object_percentile)
        center, radius = n.center, 1.0 / n.scale
    radius = min(radius, _clearance(cameras, center, cfg))
    return Normalization(center=np.asarray(center, dtype=np.float64), scale=_inv(radius))


def _clearance(cameras: Sequence[Camera], center: np.ndarray, cfg: NormalizeConfig) -> float:
    """The largest object radius that keeps every camera outside the sphere by the configured margin."""
    o, _ = optical_axes(cameras)
    return cfg.camera_clearance * float(np.linalg.norm(o - center, axis=1).min())


def frame_radius(cameras: Sequence[Camera], center: np.ndarray) -> float:
    """Median over the cameras of the half-diagonal of the view at the centre's distance: the sphere that holds
    each photo's whole frame there."""
    return float(np.median([np.linalg.norm(c.center - center) * np.hypot(c.width / 2.0 / c.fx, c.height / 2.0 / c.fy)
                            for c in cameras]))


def grow_to_frame(n: Normalization, cameras: Sequence[Camera], cfg: NormalizeConfig) -> Normalization | None:
    """The object's sphere grown to hold the frame at its depth (cameras kept outside); None if it would not grow.

    Why: without masks whatever the photos show outside the sphere goes to the background model, which sees
    a desk or a sheet in few views from a narrow angle and does not carry it to the held-out ones; and sparse
    points often sit on the textured top of an object only (figurine_colmap: the crown and the face), so the
    sphere fitted to them cuts the rest of the object off (examples/benchmarks.md, 2026-12-22)."""
    grown = min(frame_radius(cameras, n.center), _clearance(cameras, n.center, cfg))
    if not grown > 1.01 / n.scale:
        return None
    return Normalization(center=np.asarray(n.center, dtype=np.float64), scale=_inv(grown))


def normalize_outdoor(cameras: Sequence[Camera], points: np.ndarray | None, cfg: NormalizeConfig) -> Normalization:
    """Foreground (what the cameras orbit) in the unit sphere; the rest is left to the background model."""
    return _orbit_normalization(cameras, points, cfg, "median", cfg.outdoor_percentile)


def normalize_indoor(cameras: Sequence[Camera], points: np.ndarray | None, cfg: NormalizeConfig) -> Normalization:
    """Robust bounding box of the points (and the cameras, which stand inside the room) into [-1, 1]^3."""
    o, _ = optical_axes(cameras)
    if points is not None and len(points) >= cfg.min_points:
        p = np.asarray(points, dtype=np.float64)
        lo = np.minimum(np.percentile(p, cfg.indoor_percentile, axis=0), o.min(0))
        hi = np.maximum(np.percentile(p, 100.0 - cfg.indoor_percentile, axis=0), o.max(0))
    else:
        # No geometry: the cameras' box grown by the typical viewing distance is all we can say.
        lo, hi = o.min(0), o.max(0)
        grow = max(float(np.linalg.norm(hi - lo)) * 0.25, 1e-3)
        lo, hi = lo - grow, hi + grow
    center = (lo + hi) / 2.0
    half = float((hi - lo).max()) / 2.0
    if not half > 0:
        raise InputError("cannot normalise an indoor scene whose cameras and points all coincide")
    return Normalization(center=center, scale=1.0 / (half * cfg.margin))


def compute_normalization(
    kind: str, cameras: Sequence[Camera], points: np.ndarray | None = None, cfg: NormalizeConfig | None = None
) -> Normalization:
    """Normalisation for a scene of `kind` ("object", "indoor", "outdoor") from its cameras and sparse points."""
    cfg = cfg or NormalizeConfig()
    if kind not in KINDS:
        raise InputError(f"unknown scene kind {kind!r} (expected one of {', '.join(KINDS)})")
    if len(cameras) == 0:
        raise InputError("cannot normalise a scene without cameras")
    fn = {"object": normalize_object, "indoor": normalize_indoor, "outdoor": normalize_outdoor}[kind]
    n = fn(cameras, points, cfg)
    if not (np.all(np.isfinite(n.center)) and np.isfinite(n.scale) and n.scale > 0):
        raise InputError("normalisation failed: cameras are degenerate (all at one place or looking in parallel)")
    return n
