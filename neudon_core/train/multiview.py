"""Multi-view photo-consistency for the Geo-NeuS and NeuralWarp presets (issue 17), and their geometry.

Why here and not in the renderer: both terms look at *other* training images through the rendered surface,
so they need every training image in memory and the cameras of all views; the renderer only sees rays.

- A reference patch (an odd square of pixels around the ray's pixel, in the ray's own image) is carried to a
  source view through the plane tangent to the surface at a point x with normal n: each patch pixel's ray
  from the reference camera is cut with the plane and the cut projected into the source camera. That is the
  plane-induced homography H = K_s (R - t n^T / d) K_r^-1, written per pixel so it needs no matrix algebra
  and stays differentiable in x and n.
- Photo-consistency is the normalised cross-correlation (NCC) of grey patches: 1 for equal patches, and
  blind to the exposure and white-balance changes between photos that an L1 on colours is not.
"""

from __future__ import annotations

import numpy as np
import torch

from ..render.renderer import RenderOutput

NCC_EPS = 1e-4  # variance floor: a flat patch carries no evidence (its NCC is ~0, not undefined)


def patch_offsets(size: int, device=None) -> torch.Tensor:
    """(P, 2) pixel offsets of a size x size patch centred on (0, 0)."""
    h = size // 2
    r = torch.arange(-h, h + 1, dtype=torch.float32, device=device)
    yy, xx = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)


def neighbour_table(c2w: np.ndarray, k: int) -> np.ndarray:
    """(N, k) the k nearest views of each training view whose optical axes are within 60 degrees (-1: none)."""
    c, z = c2w[:, :3, 3], c2w[:, :3, 2]
    out = np.full((len(c2w), k), -1, dtype=np.int64)
    for i in range(len(c2w)):
        cand = np.flatnonzero((z @ z[i] > 0.5) & (np.arange(len(c2w)) != i))
        near = cand[np.argsort(np.linalg.norm(c[cand] - c[i], axis=1))][:k]
        out[i, : len(near)] = near
    return out


def plane_warp(px: torch.Tensor, intr_r: torch.Tensor, c2w_r: torch.Tensor, x: torch.Tensor, n: torch.Tensor,
               intr_s: torch.Tensor, c2w_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference pixels (R, P, 2) -> their source-view pixels (R, P, 2) through the plane (x, n) of each ray.

    intr (R, 4) [fx, fy, cx, cy], c2w (R, 4, 4) for the reference and the source camera of each ray; x, n (R, 3).
    Also returns `valid` (R, P): the plane is hit in front of the reference camera and seen from the front of
    the source camera."""
    fx, fy, cx, cy = (intr_r[:, i, None] for i in range(4))
    dc = torch.stack([(px[..., 0] - cx) / fx, (px[..., 1] - cy) / fy, torch.ones_like(px[..., 0])], -1)  # (R, P, 3)
    d = torch.einsum("rij,rpj->rpi", c2w_r[:, :3, :3], dc)
    o = c2w_r[:, None, :3, 3]
    denom = (d * n[:, None]).sum(-1)
    safe = torch.where(denom.abs() > 1e-6, denom, torch.full_like(denom, 1e-6))
    t = ((x[:, None] - o) * n[:, None]).sum(-1) / safe
    X = o + t[..., None] * d  # (R, P, 3) the patch on the plane
    R_s = c2w_s[:, :3, :3]
    Xc = torch.einsum("rji,rpj->rpi", R_s, X - c2w_s[:, None, :3, 3])  # world -> source camera (R^T (X - c))
    z = Xc[..., 2]
    zs = torch.where(z > 1e-6, z, torch.full_like(z, 1e-6))
    u = intr_s[:, 0, None] * Xc[..., 0] / zs + intr_s[:, 2, None]
    v = intr_s[:, 1, None] * Xc[..., 1] / zs + intr_s[:, 3, None]
    valid = (t > 0) & (z > 1e-6) & (denom.abs() > 1e-6)
    return torch.stack([u, v], -1), valid


class GreyImages:
    """Every training image as grey floats in one flat tensor, sampled bilinearly at continuous pixels."""

    def __init__(self, rgb_u8: torch.Tensor, offsets: torch.Tensor, wh: torch.Tensor):
        w = torch.tensor([0.299, 0.587, 0.114], device=rgb_u8.device)
        self.grey = (rgb_u8.float() / 255.0) @ w
        self.offsets, self.wh = offsets, wh

    def sample(self, img: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Image indices (...,) and pixel coordinates (..., 2) (pixel centres at +0.5) -> grey (...), inside (...)."""
        W = self.wh[img, 0].to(uv.dtype)
        H = self.wh[img, 1].to(uv.dtype)
        x = uv[..., 0] - 0.5
        y = uv[..., 1] - 0.5
        inside = (x >= 0) & (y >= 0) & (x <= W - 1) & (y <= H - 1)
        x = torch.minimum(x.clamp_min(0), W - 1)
        y = torch.minimum(y.clamp_min(0), H - 1)
        x0, y0 = x.floor(), y.floor()
        x1, y1 = torch.minimum(x0 + 1, W - 1), torch.minimum(y0 + 1, H - 1)
        ax, ay = x - x0, y - y0
        base = self.offsets[img]
        Wl = self.wh[img, 0]

        def g(xx, yy):
            return self.grey[base + yy.long() * Wl + xx.long()]

        top = g(x0, y0) * (1 - ax) + g(x1, y0) * ax
        bot = g(x0, y1) * (1 - ax) + g(x1, y1) * ax
        return top * (1 - ay) + bot * ay, inside


def ncc(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Normalised cross-correlation of patches (..., P) -> (...) in [-1, 1]."""
    a = a - a.mean(-1, keepdim=True)
    b = b - b.mean(-1, keepdim=True)
    cov = (a * b).mean(-1)
    return cov / torch.sqrt((a * a).mean(-1) * (b * b).mean(-1) + NCC_EPS**2)


def photo_consistency(images: GreyImages, img_r: torch.Tensor, pix: torch.Tensor, x: torch.Tensor, n: torch.Tensor,
                      intr: torch.Tensor, c2w: torch.Tensor, neighbours: torch.Tensor, size: int,
                      visible=None, best: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """1 - NCC between each ray's reference patch and its source views through the plane (x, n).

    img_r (R,) training-image index of each ray, pix (R, 2) its pixel, x / n (R, 3); neighbours (N, K).
    `visible(x, centres)` -> (R, K) bool masks occluded source views (NeuralWarp); `best` > 0 keeps the mean
    of the best that many source views per ray (Geo-NeuS). Returns the per-ray cost (R,) and its validity (R,)."""
    off = patch_offsets(size, pix.device)
    pr = pix[:, None, :] + off[None]  # (R, P, 2)
    ref, inside_r = images.sample(img_r[:, None].expand(-1, off.shape[0]), pr)
    src = neighbours[img_r]  # (R, K)
    K = src.shape[1]
    ok_view = src >= 0
    s_idx = src.clamp_min(0)
    R = pix.shape[0]
    rep = lambda t: t[:, None].expand(R, K, *t.shape[1:]).reshape(R * K, *t.shape[1:])  # noqa: E731
    uv, valid = plane_warp(rep(pr), rep(intr[img_r]), rep(c2w[img_r]), rep(x), rep(n),
                           intr[s_idx.reshape(-1)], c2w[s_idx.reshape(-1)])
    val, inside = images.sample(s_idx.reshape(-1)[:, None].expand(-1, off.shape[0]), uv)
    cost = (1.0 - ncc(rep(ref), val)).reshape(R, K)
    good = ((valid & inside).all(-1)).reshape(R, K) & ok_view & inside_r.all(-1)[:, None]
    if visible is not None:
        good = good & visible(x, c2w[s_idx][..., :3, 3])
    if best > 0:  # the best source views only: the others may not see the point at all
        big = torch.where(good, cost, torch.full_like(cost, 1e3))
        kb = min(best, K)
        top, _ = torch.topk(big, kb, dim=1, largest=False)
        keep = top < 1e3
        n_ok = keep.sum(1)
        per_ray = torch.where(keep, top, torch.zeros_like(top)).sum(1) / n_ok.clamp_min(1)
        return per_ray, n_ok > 0
    n_ok = good.sum(1)
    per_ray = torch.where(good, cost, torch.zeros_like(cost)).sum(1) / n_ok.clamp_min(1)
    return per_ray, n_ok > 0


def surface_crossing(f: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """First outside-to-inside sign change of the SDF along each ray (R, S) -> t of the zero by linear
    interpolation (differentiable in f; Geo-NeuS's surface point) and whether the ray has one."""
    pos, neg = f[:, :-1] > 0, f[:, 1:] <= 0
    cross = pos & neg
    has = cross.any(1)
    i = torch.argmax(cross.to(torch.int8), dim=1)
    f0 = f.gather(1, i[:, None])[:, 0]
    f1 = f.gather(1, (i + 1)[:, None])[:, 0]
    t0 = t.gather(1, i[:, None])[:, 0]
    t1 = t.gather(1, (i + 1)[:, None])[:, 0]
    # t = t0 + f0 * (t1 - t0) / (f0 - f1), with the inverse slope held fixed: the gradient then moves the zero
    # along the ray by f0's change (bounded), not by 1 / (f0 - f1)^2, which blows up where two samples have
    # nearly the same SDF (a geo-neus fit diverged on it: examples/design-notes.md)
    den = (f0 - f1).detach()
    slope = ((t1 - t0) / torch.where(den > 1e-9, den, torch.full_like(den, 1e-9))).clamp(max=10.0)
    step = (f0 * slope).clamp(min=torch.zeros_like(t0), max=(t1 - t0))
    return t0 + step, has


def sparse_point_sdf(sdf_fn, points: torch.Tensor) -> torch.Tensor:
    """Geo-NeuS's explicit SDF supervision: SfM points lie on the surface, so mean |f(p)| over them."""
    return sdf_fn(points).abs().mean()


def segment_visible(sdf_fn, x: torch.Tensor, centres: torch.Tensor, n_steps: int = 8, margin: float = 0.02) -> torch.Tensor:
    """Whether the segment from each source camera centre (R, K, 3) to x (R, 3) stays outside the solid
    (NeuralWarp's occlusion mask): SDF at n_steps points short of x by `margin`, no gradient."""
    with torch.no_grad():
        R, K, _ = centres.shape
        d = x[:, None] - centres
        L = d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        s = torch.linspace(0.0, 1.0, n_steps + 2, device=x.device)[1:-1]
        pts = centres[:, :, None] + (d / L)[:, :, None] * (s[None, None, :, None] * (L[:, :, None] - margin).clamp_min(0))
        f = sdf_fn(pts.reshape(-1, 3)).reshape(R, K, n_steps)
        return (f > 0).all(-1)


class MultiViewTerms:
    """The Geo-NeuS / NeuralWarp losses of one run: holds the grey images, the view neighbours and the
    sparse points, and turns a rendered batch into loss terms (`parts(...)`)."""

    def __init__(self, cfg, scene, data, device):
        lc = cfg.loss
        self.cfg = cfg
        self.points = None
        self.points_note = ""
        if lc.points > 0:
            self.points, self.points_note = _normalised_points(scene, device, lc.points_from)
        self.images = None
        if lc.ncc > 0 or lc.warp > 0:
            self.images = GreyImages(data.rgb, data.offsets, data.wh)
            self.neighbours = torch.from_numpy(neighbour_table(data.c2w.cpu().numpy(), lc.mv_views)).to(device)
            self.intr, self.c2w = data.intr, data.c2w

    def active(self, step: int) -> bool:
        return step >= self.cfg.loss.mv_start * self.cfg.train.iters

    def parts(self, fields, batch: dict, out: RenderOutput, step: int) -> dict[str, tuple[float, torch.Tensor]]:
        lc = self.cfg.loss
        parts: dict[str, tuple[float, torch.Tensor]] = {}
        if self.points is not None and len(self.points):
            pick = self.points[torch.randint(len(self.points), (min(lc.points_batch, len(self.points)),))]
            parts["points"] = (lc.points, sparse_point_sdf(fields.geometry.sdf, pick))
        if self.images is None or not self.active(step):
            return parts
        w = out.weights
        R, S = w.shape
        sel = torch.arange(min(R, lc.mv_rays), device=w.device)
        img, pix = batch["image_ids"][sel], torch.stack([batch["px"][sel], batch["py"][sel]], -1)
        o, d = batch["o"][sel], batch["d"][sel]
        if lc.ncc > 0:  # Geo-NeuS: the zero crossing, its analytic normal, the best source views
            f = out.f.reshape(R, S)[sel]
            t0, has = surface_crossing(f, out.mids[sel])
            if has.any():
                x = o[has] + d[has] * t0[has, None]
                _, _, _, g = fields.geometry.forward_with_grad(x)
                cost, ok = photo_consistency(self.images, img[has], pix[has], x, torch.nn.functional.normalize(g, dim=-1),
                                             self.intr, self.c2w, self.neighbours, lc.mv_patch, best=lc.mv_best)
                if ok.any():
                    parts["ncc"] = (lc.ncc, cost[ok].mean())
        if lc.warp > 0:  # NeuralWarp: the heaviest samples of each ray, weighted, occluded views masked
            k = min(lc.warp_samples, S)
            ws, idx = w[sel].topk(k, dim=1)
            xs = out.x.reshape(R, S, 3)[sel].gather(1, idx[..., None].expand(-1, -1, 3)).reshape(-1, 3)
            gs = out.grad.reshape(R, S, 3)[sel].gather(1, idx[..., None].expand(-1, -1, 3)).reshape(-1, 3)
            rep = lambda t: t[:, None].expand(-1, k, *t.shape[1:]).reshape(-1, *t.shape[1:])  # noqa: E731
            vis = lambda x, c: segment_visible(fields.geometry.sdf, x, c)  # noqa: E731
            cost, ok = photo_consistency(self.images, rep(img), rep(pix), xs.detach(),
                                         torch.nn.functional.normalize(gs, dim=-1), self.intr, self.c2w,
                                         self.neighbours, lc.mv_patch, visible=vis)
            wv = ws.reshape(-1) * ok.to(ws.dtype)
            if float(wv.detach().sum()) > 1e-6:
                parts["warp"] = (lc.warp, (wv * cost).sum() / wv.detach().sum().clamp_min(1e-6))
        return parts


def _world_points(scene, train, source: str) -> tuple[np.ndarray, str]:
    """Surface points in world units and where they came from: (`lines`) the photos' 3D lines, or the
    scene's sparse points (kept by prepare) or, if it has none, points triangulated now from the poses."""
    if source == "lines":
        from ..scene.line_points import scene_line_points

        return scene_line_points(scene, train)
    pts = scene.load_points()
    if pts is not None and len(pts):
        return pts, f"{len(pts):,} sparse points from the scene"
    from ..scene.triangulate import triangulate_posed

    pts = triangulate_posed(scene.root, train)
    return pts, f"{len(pts):,} sparse points triangulated from the training views now (the scene keeps none)"


def _normalised_points(scene, device, source: str = "scene") -> tuple[torch.Tensor, str]:
    """`_world_points`, normalised, inside the region of interest."""
    pts, note = _world_points(scene, [scene.frames[i] for i in scene.split_indices("train")], source)
    p = scene.normalization.to_normalized(np.asarray(pts, dtype=np.float64))
    inside = np.all(np.abs(p) <= 1.0, axis=1) if scene.kind == "indoor" else np.linalg.norm(p, axis=1) <= 1.0
    p = p[inside]
    return torch.tensor(p, dtype=torch.float32, device=device), note + f", {len(p):,} inside the region"
