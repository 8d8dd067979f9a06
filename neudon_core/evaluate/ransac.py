"""A seeded RANSAC similarity between corresponding point sets (the T&T trajectory alignment).

Why ours: open3d's correspondence RANSAC runs its hypotheses on several threads, so two calls with one seed can
pick different transforms (20 seeded calls gave two results), and a report must be reproducible.
"""

from __future__ import annotations

import numpy as np

BATCH = 2048  # hypotheses evaluated together


def umeyama(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares similarities (B, 4, 4) taking src (B, n, 3) onto dst (B, n, 3) (Umeyama 1991)."""
    ms, md = src.mean(1, keepdims=True), dst.mean(1, keepdims=True)
    a, b = src - ms, dst - md
    cov = np.einsum("bni,bnj->bij", b, a) / src.shape[1]
    U, D, Vt = np.linalg.svd(cov)
    S = np.tile(np.eye(3), (len(src), 1, 1))
    S[np.linalg.det(U) * np.linalg.det(Vt) < 0, 2, 2] = -1.0
    R = U @ S @ Vt
    var = (a**2).sum((1, 2)) / src.shape[1]
    scale = np.einsum("bi,bii->b", D, S) / np.maximum(var, 1e-300)
    T = np.tile(np.eye(4), (len(src), 1, 1))
    T[:, :3, :3] = scale[:, None, None] * R
    T[:, :3, 3] = md[:, 0] - np.einsum("bij,bj->bi", T[:, :3, :3], ms[:, 0])
    return T


def ransac_similarity(src: np.ndarray, dst: np.ndarray, distance: float, n: int = 6, max_iteration: int = 100_000,
                      confidence: float = 0.999, seed: int = 0) -> tuple[np.ndarray, float]:
    """(4x4 similarity src -> dst, inlier share); the best hypothesis refitted on its inliers."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    N = len(src)
    rng = np.random.default_rng(seed)
    best_count, best_rmse, best_T = -1, np.inf, np.eye(4)
    done = 0
    while done < max_iteration:
        B = min(BATCH, max_iteration - done)
        pick = np.argsort(rng.random((B, N)), axis=1)[:, :n]
        T = umeyama(src[pick], dst[pick])
        moved = np.einsum("bij,nj->bni", T[:, :3, :3], src) + T[:, None, :3, 3]
        err = np.linalg.norm(moved - dst[None], axis=-1)
        inl = err < distance
        count = inl.sum(1)
        rmse = np.sqrt(np.where(inl, err**2, 0).sum(1) / np.maximum(count, 1))
        k = int(np.lexsort((rmse, -count))[0])
        if count[k] > best_count or (count[k] == best_count and rmse[k] < best_rmse):
            best_count, best_rmse, best_T = int(count[k]), float(rmse[k]), T[k]
        done += B
        w = best_count / N
        if w >= 1.0 or (w > 0 and done >= np.log(1 - confidence) / np.log(max(1e-300, 1 - w**n))):
            break
    err = np.linalg.norm(src @ best_T[:3, :3].T + best_T[:3, 3] - dst, axis=1)
    inl = err < distance
    if inl.sum() >= max(3, n):
        best_T = umeyama(src[inl][None], dst[inl][None])[0]
        err = np.linalg.norm(src @ best_T[:3, :3].T + best_T[:3, 3] - dst, axis=1)
    return best_T, float((err < distance).mean())
