"""The Manhattan frame of a capture from the straight lines in its photos (vanishing directions).

Why: the Manhattan prior (train/manhattan.py) pulls plain surfaces' normals to three room axes, and an axis
a few degrees off tilts every wall by as much; axes refined from the rendered normals drift with the
geometry being learned (examples/design-notes.md). The photos' edges (wall junctions, door and table edges, floor boards) fix
the axes independently of the geometry being learned: a segment seen by a camera spans a plane through the
camera centre, and the 3D line lies in it, so a vertical line's plane contains the vertical and a
horizontal line's direction is the horizontal in its plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .images import read_rgb
from .model import Frame

MAX_SIDE = 640  # segments are found on this size (finer adds short, noisy ones)
MIN_LENGTH = 0.04  # of the image diagonal: shorter segments fix a direction poorly
MAX_VIEWS = 48
VERTICAL_CANDIDATE = 0.25  # |plane normal . cameras' up| below this: a segment that may be vertical
MAX_TILT_DEG = 25.0  # the vertical found may differ from the cameras' mean up by at most this
INLIER = np.sin(np.deg2rad(1.0))  # a segment fits an axis when its plane holds the axis within 1 degree
MIN_SUPPORT = 20  # segments per axis family below which the photos do not fix the frame


@dataclass(frozen=True)
class Segments:
    """One photo's line segments as seen from its camera (world frame)."""
    m: np.ndarray  # (N, 3) unit normals of the planes through the camera centre and each segment
    length: np.ndarray  # (N,) pixels at the detection size
    d1: np.ndarray  # (N, 3) unit ray directions to the two end points
    d2: np.ndarray
    center: np.ndarray  # (3,) the camera centre


@dataclass(frozen=True)
class LineFrame:
    axes: np.ndarray  # (3, 3) columns: two horizontal axes, the vertical (world frame)
    segments: int  # segments used
    support: tuple[int, int, int]  # inlier segments per axis
    tilt_deg: float  # angle between the vertical found and the cameras' mean up


def segment_planes(path: Path, frame: Frame) -> Segments:
    """The image's line segments: the planes through the camera centre and each, their end rays, lengths."""
    import cv2

    img = read_rgb(path)
    h, w = img.shape[:2]
    f = min(1.0, MAX_SIDE / max(h, w))
    grey = (img.mean(-1) * 255).astype(np.uint8) if img.dtype != np.uint8 else img.mean(-1).astype(np.uint8)
    if f < 1.0:
        grey = cv2.resize(grey, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    lines = cv2.createLineSegmentDetector().detect(grey)[0]
    c2w = np.asarray(frame.camera.c2w, np.float64)
    if lines is None:
        z = np.zeros((0, 3))
        return Segments(z, np.zeros(0), z, z, c2w[:3, 3].copy())
    seg = lines.reshape(-1, 4).astype(np.float64)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    keep = length >= MIN_LENGTH * np.hypot(*grey.shape[:2])
    seg, length = seg[keep], length[keep]
    cam = frame.camera
    sx, sy = grey.shape[1] / cam.width, grey.shape[0] / cam.height
    kinv = np.linalg.inv(np.diag([sx, sy, 1.0]) @ cam.K)
    d1 = np.c_[seg[:, :2], np.ones(len(seg))] @ kinv.T @ c2w[:3, :3].T
    d2 = np.c_[seg[:, 2:], np.ones(len(seg))] @ kinv.T @ c2w[:3, :3].T
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    m = np.cross(d1, d2)
    m /= np.linalg.norm(m, axis=1, keepdims=True).clip(1e-12)
    return Segments(m, length, d1, d2, c2w[:3, 3].copy())


def plane_basis(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that span the plane normal to the unit vector v (right-handed with it)."""
    h = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(h, v)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(v, e1)


def _vertical(m: np.ndarray, w: np.ndarray, up: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
    """RANSAC over pairs of candidate segments (their planes meet in a vanishing direction), then the
    least-squares direction in the inliers' planes."""
    cand = np.flatnonzero(np.abs(m @ up) < VERTICAL_CANDIDATE)
    if len(cand) < MIN_SUPPORT:
        return None
    best, best_score = None, 0.0
    for _ in range(600):
        i, j = rng.choice(cand, 2, replace=False)
        v = np.cross(m[i], m[j])
        n = np.linalg.norm(v)
        if n < 1e-6:
            continue
        v /= n
        v = v if v @ up >= 0 else -v
        if np.degrees(np.arccos(np.clip(v @ up, -1, 1))) > MAX_TILT_DEG:
            continue
        score = w[np.abs(m @ v) < INLIER].sum()
        if score > best_score:
            best, best_score = v, score
    if best is None:
        return None
    for _ in range(3):
        inl = np.abs(m @ best) < INLIER
        _, vec = np.linalg.eigh((m[inl] * w[inl, None]).T @ m[inl])
        best = vec[:, 0] if vec[:, 0] @ best >= 0 else -vec[:, 0]
    return best


def _horizontal(m: np.ndarray, w: np.ndarray, v: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
    """Yaw of the first horizontal axis: each non-vertical segment's horizontal direction (m x v), folded
    into 90 degrees (the two horizontal axes are one family there); the weighted circular mode, refined."""
    h = np.cross(m, v)
    s = np.linalg.norm(h, axis=1)
    ok = (np.abs(m @ v) > INLIER * 3) & (s > 0.25)  # planes nearly horizontal leave the direction open
    if ok.sum() < MIN_SUPPORT:
        return None
    e1, e2 = plane_basis(v)
    theta = np.arctan2(h[ok] @ e2, h[ok] @ e1)
    phi = np.mod(4.0 * theta, 2 * np.pi)  # period 90 degrees -> a full circle
    ww = w[ok] * s[ok] ** 2
    bins = np.deg2rad(np.arange(0, 360, 2.0))
    hist = np.array([(ww * np.cos(phi - b).clip(0) ** 40).sum() for b in bins])  # a ~8 degree (in 4 theta) window
    mode = bins[int(hist.argmax())]
    for width in (np.deg2rad(12.0), np.deg2rad(4.0)):
        near = np.abs(np.angle(np.exp(1j * (phi - mode)))) < width
        mode = float(np.angle((ww[near] * np.exp(1j * phi[near])).sum()))
    return mode / 4.0, e1, e2


def view_segments(root: Path, frames: Sequence[Frame], max_views: int = MAX_VIEWS) -> list[Segments]:
    """The segments of up to `max_views` photos spread over the capture."""
    pick = np.linspace(0, len(frames) - 1, min(max_views, len(frames))).round().astype(int)
    return [segment_planes(root / frames[k].file, frames[k]) for k in dict.fromkeys(pick.tolist())]


def line_frame(root: Path, frames: Sequence[Frame], up: np.ndarray, seed: int = 0,
               segs: list[Segments] | None = None) -> LineFrame | None:
    """The Manhattan frame the photos' straight lines agree on, or None when they do not fix one (too few
    lines: a cave, a garden)."""
    up = np.asarray(up, np.float64)
    up = up / np.linalg.norm(up)
    segs = view_segments(root, frames) if segs is None else segs
    if not segs:
        return None
    m, w = np.concatenate([s.m for s in segs]), np.concatenate([s.length for s in segs])
    rng = np.random.default_rng(seed)
    v = _vertical(m, w, up, rng)
    if v is None:
        return None
    hz = _horizontal(m, w, v)
    if hz is None:
        return None
    yaw, e1, e2 = hz
    x = np.cos(yaw) * e1 + np.sin(yaw) * e2
    y = np.cross(v, x)
    axes = np.stack([x, y, v], axis=1)
    support = tuple(int((np.abs(m @ axes[:, j]) < INLIER).sum()) for j in range(3))  # lines along each axis
    if min(support) < MIN_SUPPORT:
        return None
    tilt = float(np.degrees(np.arccos(np.clip(v @ up, -1.0, 1.0))))
    return LineFrame(axes=axes, segments=int(len(m)), support=support, tilt_deg=tilt)
