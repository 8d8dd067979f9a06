"""Ray-cast renderer for the synthetic scenes: open3d ray casting + a fixed procedural shader.

The pixel colour is a deterministic function of the mesh and the camera only:
- every pixel averages k x k rays through a fixed regular grid of sub-pixel points (no random jitter),
  so supersampling is reproducible; with k = 1 the ray goes through the pixel centre (+0.5);
- a hit's position is interpolated in float64 from the triangle's vertices with the hit barycentrics;
- its shading normal is interpolated from per-corner "auto-smooth" normals (area-weighted normals of
  the faces around a vertex that lie within `CREASE_DEG` of the face), so smooth parts shade smoothly
  and box edges stay sharp;
- colour = albedo(world position) * (ambient + sum_i w_i max(0, n . l_i)) with lights fixed in the
  world (no headlight), i.e. a function of world position and normal only, never of the view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.model import Camera, Normalization
from .geometry import object_albedo, room_albedo

CREASE_DEG = 30.0


@dataclass(frozen=True)
class Lighting:
    ambient: float
    lights: tuple[tuple[tuple[float, float, float], float], ...]  # (direction to the light, weight)


OBJECT_LIGHTING = Lighting(0.3, (((0.45, -0.35, 0.82), 0.62), ((-0.6, 0.55, 0.1), 0.22)))
ROOM_LIGHTING = Lighting(0.38, (((0.3, 0.2, 0.93), 0.5), ((-0.5, -0.6, -0.35), 0.25)))


@dataclass(frozen=True)
class ShaderSpec:
    """What the shader needs besides the mesh: which scene, its fixed world frame, the background."""

    kind: str  # "object" or "room"
    frame: Normalization  # the generator's fixed world -> normalised map the albedo is defined in
    background: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Realism:
    """What makes a photo not a clean render (issue: uncertainty on captures that look real).

    Why: on a noise-free Lambertian render a textureless wall has zero colour residual, so an NLL on colour
    has nothing to learn there; real captures have sensor noise, exposure and white-balance changes
    between images and view-dependent highlights. All zeros = the clean renderer.
    """

    noise: float = 0.0  # sensor noise: Gaussian sigma in [0, 1] colour units, per pixel and channel
    gain: float = 0.0  # per-image exposure: gain = exp(N(0, gain))
    white_balance: float = 0.0  # per-image, per-channel gain exp(N(0, white_balance)) (mean over channels 1)
    specular: float = 0.0  # Blinn-Phong highlight weight of the first light (view-dependent)
    shininess: float = 40.0

    @property
    def clean(self) -> bool:
        return self.noise == 0 and self.gain == 0 and self.white_balance == 0 and self.specular == 0


CLEAN = Realism()
REALISTIC = Realism(noise=0.01, gain=0.05, white_balance=0.02, specular=0.2, shininess=40.0)
REALISM = {"clean": CLEAN, "realistic": REALISTIC}


def photo_effects(rgb: np.ndarray, realism: Realism, rng: np.random.Generator) -> np.ndarray:
    """Exposure, white balance and sensor noise of one image (HxWx3 in [0, 1]), drawn from `rng`."""
    if realism.gain == 0 and realism.white_balance == 0 and realism.noise == 0:
        return rgb
    g = np.exp(rng.normal(0.0, realism.gain)) if realism.gain > 0 else 1.0
    wb = np.exp(rng.normal(0.0, realism.white_balance, 3)) if realism.white_balance > 0 else np.ones(3)
    wb = wb / wb.mean()
    out = rgb * (g * wb)[None, None, :]
    if realism.noise > 0:
        out = out + rng.normal(0.0, realism.noise, out.shape)
    return np.clip(out, 0.0, 1.0)


@dataclass
class RenderResult:
    rgb: np.ndarray  # HxWx3 float64 in [0, 1], composited over the background
    alpha: np.ndarray  # HxW float64, fraction of sub-pixel rays that hit the mesh


def corner_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = CREASE_DEG) -> np.ndarray:
    """(F, 3, 3) unit shading normal at each face corner (auto-smooth with a crease angle)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    fa = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # 2 * area * normal
    fn = fa / np.maximum(np.linalg.norm(fa, axis=1, keepdims=True), 1e-300)
    corner_v = f.ravel()
    corner_f = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(corner_v, kind="stable")
    sv = corner_v[order]
    starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    counts = np.diff(np.r_[starts, len(sv)])
    group = np.repeat(np.arange(len(starts)), counts)  # group of each sorted corner
    per = counts[group]  # neighbours of each sorted corner (incl. itself)
    i_idx = np.repeat(np.arange(len(sv)), per)
    offs = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
    j_idx = np.repeat(starts[group], per) + offs
    ci, cj = order[i_idx], order[j_idx]  # corner ids
    fi, fj = corner_f[ci], corner_f[cj]
    keep = np.einsum("ij,ij->i", fn[fi], fn[fj]) >= np.cos(np.deg2rad(crease_deg))
    ci, fj = ci[keep], fj[keep]
    out = np.stack([np.bincount(ci, weights=fa[fj, k], minlength=3 * len(f)) for k in range(3)], axis=1)
    n = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(n > 0, out / np.maximum(n, 1e-300), np.repeat(fn, 3, axis=0))
    return out.reshape(len(f), 3, 3)


def shade(points_world: np.ndarray, normals: np.ndarray, spec: ShaderSpec, view_dirs: np.ndarray | None = None,
          realism: Realism = CLEAN) -> np.ndarray:
    """Colour of surface points: procedural albedo times fixed directional lights plus ambient, plus a
    white Blinn-Phong highlight of the first light when `realism.specular` > 0 (needs `view_dirs`)."""
    x = spec.frame.to_normalized(points_world)
    if spec.kind == "object":
        albedo, _ = object_albedo(x)
        lighting = OBJECT_LIGHTING
    else:
        albedo, _ = room_albedo(x, normals)
        lighting = ROOM_LIGHTING
    light = np.full(len(x), lighting.ambient)
    for d, w in lighting.lights:
        d = np.asarray(d, dtype=np.float64)
        d = d / np.linalg.norm(d)
        light += w * np.clip(normals[:, 0] * d[0] + normals[:, 1] * d[1] + normals[:, 2] * d[2], 0.0, None)
    rgb = albedo * light[:, None]
    if realism.specular > 0 and view_dirs is not None:
        d = np.asarray(lighting.lights[0][0], dtype=np.float64)
        h = d / np.linalg.norm(d) - view_dirs / np.linalg.norm(view_dirs, axis=1, keepdims=True)
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        rgb = rgb + realism.specular * np.clip((normals * h).sum(1), 0.0, None)[:, None] ** realism.shininess
    return np.clip(rgb, 0.0, 1.0)


def subpixel_offsets(spp: int) -> np.ndarray:
    """(spp*spp, 2) fixed offsets inside a pixel; spp=1 gives the pixel centre (0.5, 0.5)."""
    s = (np.arange(spp) + 0.5) / spp
    ox, oy = np.meshgrid(s, s, indexing="xy")
    return np.stack([ox.ravel(), oy.ravel()], axis=1)


def pixel_rays(camera: Camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame origins and (unnormalised, z-depth-1) directions for continuous pixel coordinates."""
    d_cam = np.stack(
        [(pixels[:, 0] - camera.cx) / camera.fx, (pixels[:, 1] - camera.cy) / camera.fy, np.ones(len(pixels))], 1
    )
    R = camera.c2w[:3, :3]
    d = d_cam[:, :1] * R[:, 0] + d_cam[:, 1:2] * R[:, 1] + R[:, 2]  # R @ d_cam (no BLAS threads)
    o = np.broadcast_to(camera.c2w[:3, 3], d.shape)
    return o, d


class MeshRenderer:
    """Holds the ray-casting scene and the shading normals of one mesh (world frame)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spec: ShaderSpec, spp: int = 3,
                 realism: Realism = CLEAN):
        import open3d as o3d

        self.v = np.asarray(vertices, dtype=np.float64)
        self.f = np.asarray(faces, dtype=np.int64)
        self.spec, self.spp, self.realism = spec, int(spp), realism
        self.cn = corner_normals(self.v, self.f)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(self.v.astype(np.float32)), o3d.core.Tensor(self.f.astype(np.uint32))
        )

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """-> hit mask (N,), world points (N,3), shading normals (N,3), t along `dirs` (N,)."""
        import open3d as o3d

        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
        uv = ans["primitive_uvs"].numpy()[hit].astype(np.float64)
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        tri = self.v[self.f[prim]]  # (M,3,3)
        pts = np.einsum("mk,mkj->mj", w, tri)
        n = np.einsum("mk,mkj->mj", w, self.cn[prim])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return hit, pts, n, t

    def depth(self, camera: Camera) -> np.ndarray:
        """z-depth at the pixel centres (0 where the ray misses): the priors a depth sensor would give."""
        H, W = camera.height, camera.width
        yy, xx = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
        o, d = pixel_rays(camera, np.stack([xx.ravel(), yy.ravel()], axis=1))
        hit, _, _, t = self.cast(o, d)  # d has unit z in the camera, so t is the z-depth
        return np.where(hit, t, 0.0).reshape(H, W).astype(np.float32)

    def render(self, camera: Camera) -> RenderResult:
        H, W = camera.height, camera.width
        offs = subpixel_offsets(self.spp)  # (S,2)
        yy, xx = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        pix = np.stack([xx, yy], axis=-1).reshape(-1, 1, 2) + offs[None]  # (HW,S,2)
        o, d = pixel_rays(camera, pix.reshape(-1, 2))
        hit, pts, n, _ = self.cast(o, d)
        col = np.tile(np.asarray(self.spec.background, dtype=np.float64), (len(hit), 1))
        col[hit] = shade(pts, n, self.spec, d[hit], self.realism)
        S = len(offs)
        rgb = col.reshape(H, W, S, 3).mean(axis=2)
        alpha = hit.reshape(H, W, S).mean(axis=2)
        return RenderResult(rgb=rgb, alpha=alpha)
