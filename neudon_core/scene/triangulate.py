"""Sparse points from images with known poses (SIFT matches between neighbouring views, triangulated).

Why: readers of posed formats (transforms.json, DTU) bring cameras but no points, and a room's extent cannot
be told from its cameras alone: on icl_livingroom1 the cameras' box grown by a quarter of its diagonal held
21 % of the reference scan. A few thousand triangulated points give the indoor (and outdoor) normalisation
the geometry it needs. Matches are kept only when they agree with the known epipolar geometry, their
triangulation angle is large enough and they re-project within a few pixels in both views.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .model import Frame

MAX_SIDE = 800  # images are matched at most this large
NEIGHBOURS = 4  # each view is matched with this many others (nearest centres among those looking alike)
MIN_ANGLE_DEG = 2.0
MAX_REPROJ_PX = 2.0
MAX_EPIPOLAR_PX = 2.0


def _features(path: Path, max_side: int):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return np.zeros((0, 2)), None
    s = min(1.0, max_side / max(img.shape))
    if s < 1.0:
        img = cv2.resize(img, (int(round(img.shape[1] * s)), int(round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    kp, desc = cv2.SIFT_create(nfeatures=3000).detectAndCompute(img, None)
    xy = np.array([k.pt for k in kp], dtype=np.float64).reshape(-1, 2)
    return (xy + 0.5) / s - 0.5, desc  # back to the camera's pixel grid


def view_pairs(frames: Sequence[Frame], k: int = NEIGHBOURS) -> list[tuple[int, int]]:
    """Each view with its k nearest views among those whose optical axes are within 60 degrees."""
    c = np.stack([f.camera.c2w[:3, 3] for f in frames])
    z = np.stack([f.camera.c2w[:3, 2] for f in frames])
    pairs = set()
    for i in range(len(frames)):
        ok = (z @ z[i] > 0.5) & (np.arange(len(frames)) != i)
        cand = np.flatnonzero(ok)
        for j in cand[np.argsort(np.linalg.norm(c[cand] - c[i], axis=1))][:k]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def _fundamental(a, b) -> np.ndarray:
    """F with x_b^T F x_a = 0 for pixels of cameras a, b (OpenCV axes, world-to-camera from c2w)."""
    wa, wb = np.linalg.inv(a.c2w), np.linalg.inv(b.c2w)
    rel = wb @ np.linalg.inv(wa)
    R, t = rel[:3, :3], rel[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(b.K).T @ tx @ R @ np.linalg.inv(a.K)


def triangulate_posed(root: Path, frames: Sequence[Frame], max_side: int = MAX_SIDE) -> np.ndarray:
    """(M, 3) world points from SIFT matches of neighbouring views, checked against the known poses."""
    import cv2

    from ..progress import make_progress

    feats = []
    with make_progress(transient=True) as prog:
        task = prog.add_task("features for the scene's extent", total=len(frames), status="")
        for f in frames:
            feats.append(_features(Path(root) / f.file, max_side))
            prog.advance(task)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    out = []
    for i, j in view_pairs(frames):
        (xa, da), (xb, db) = feats[i], feats[j]
        if da is None or db is None or len(da) < 8 or len(db) < 8:
            continue
        knn = matcher.knnMatch(da, db, k=2)
        m = np.array([(p[0].queryIdx, p[0].trainIdx) for p in knn if len(p) == 2 and p[0].distance < 0.75 * p[1].distance])
        if len(m) < 8:
            continue
        a, b = frames[i].camera, frames[j].camera
        pa, pb = xa[m[:, 0]], xb[m[:, 1]]
        F = _fundamental(a, b)
        ha, hb = np.c_[pa, np.ones(len(pa))], np.c_[pb, np.ones(len(pb))]
        la = ha @ F.T  # epipolar lines of the points of a, in b
        d = np.abs((hb * la).sum(1)) / np.maximum(np.hypot(la[:, 0], la[:, 1]), 1e-12)
        keep = d < MAX_EPIPOLAR_PX
        if keep.sum() < 8:
            continue
        pa, pb = pa[keep], pb[keep]
        Pa = a.K @ np.linalg.inv(a.c2w)[:3]
        Pb = b.K @ np.linalg.inv(b.c2w)[:3]
        X = cv2.triangulatePoints(Pa, Pb, pa.T, pb.T)
        X = (X[:3] / X[3:]).T
        ok = np.isfinite(X).all(1)
        for cam, px in ((a, pa), (b, pb)):
            uv, zc = cam.project(X)
            ok &= (zc > 0) & (np.linalg.norm(uv - px, axis=1) < MAX_REPROJ_PX)
        ra, rb = X - a.c2w[:3, 3], X - b.c2w[:3, 3]
        cosang = (ra * rb).sum(1) / np.maximum(np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1), 1e-12)
        ok &= cosang < np.cos(np.radians(MIN_ANGLE_DEG))
        out.append(X[ok])
    return np.concatenate(out) if out else np.zeros((0, 3))
