"""Training pixels of a scene as flat tensors, and random ray batches drawn from them."""

from __future__ import annotations

import numpy as np
import torch

from ..memory import check_memory
from ..render.rays import camera_arrays, near_far_box, near_far_sphere, pixel_rays
from ..scene.depth_normals import normals_from_depth
from .backgrounds import backdrop_mask
from .manhattan import plain_pixels

PIXEL_BYTES = 10  # host bytes per training pixel at the peak: RGB and mask kept (4), concatenation copies (4), slack


class RaySource:
    """All training pixels (uint8 RGB, optional mask) of a scene, with per-image cameras on `device`."""

    def __init__(self, scene, device: torch.device, split: str = "train", depth: bool = False, normal: bool = False,
                 backdrop: bool = False, plain: bool = False):
        self.scene = scene
        self.device = device
        self.indices = scene.split_indices(split)
        intr, c2w = camera_arrays(scene, self.indices)
        self.intr = torch.tensor(intr, dtype=torch.float32, device=device)
        self.c2w = torch.tensor(c2w, dtype=torch.float32, device=device)
        rgbs, masks, depths, normals, backdrops, plains, sizes = [], [], [], [], [], [], []
        have_masks = all(scene.frames[i].mask is not None for i in self.indices)
        px = sum(scene.frames[i].camera.width * scene.frames[i].camera.height for i in self.indices)
        check_memory(px * (PIXEL_BYTES + (8 if depth else 0) + (24 if normal else 0)),
                     f"{scene.path}: {len(self.indices)} {split} images ({px / 1e6:.0f} Mpx)",
                     "train on smaller images: fit --downscale N (or --set train.max_side=...)")
        for i in self.indices:
            img = scene.load_image(i)
            rgbs.append(np.round(img.reshape(-1, 3) * 255).astype(np.uint8))
            sizes.append((img.shape[1], img.shape[0]))
            if have_masks:
                masks.append(scene.load_mask(i).reshape(-1))
            if backdrop:  # free space in front of a plain backdrop (objects without masks)
                backdrops.append(backdrop_mask(img).reshape(-1))
            if plain:  # no texture around the pixel (the Manhattan prior's rays)
                plains.append(plain_pixels(img).reshape(-1))
            z = scene.load_depth(i) if (depth or normal) else None  # read once: the normals come from it too
            if depth:  # z-depth in normalised units (0: no value)
                depths.append((z * scene.normalization.scale).reshape(-1).astype(np.float32))
            if normal:  # world-frame unit normals of the depth map's local planes (0: no value)
                c = scene.frames[i].camera
                n_cam = normals_from_depth(z, c.fx, c.fy, c.cx, c.cy).reshape(-1, 3)
                normals.append((n_cam @ c.c2w[:3, :3].T).astype(np.float32))
        self.rgb = torch.from_numpy(np.concatenate(rgbs)).to(device)
        self.mask = torch.from_numpy(np.concatenate(masks)).to(device) if have_masks else None
        self.depth = torch.from_numpy(np.concatenate(depths)).to(device) if depth else None
        self.normal = torch.from_numpy(np.concatenate(normals)).to(device) if normal else None
        self.backdrop = torch.from_numpy(np.concatenate(backdrops)).to(device) if backdrop else None
        self.plain = torch.from_numpy(np.concatenate(plains)).to(device) if plain else None
        self.wh = torch.tensor(sizes, dtype=torch.long, device=device)
        counts = self.wh[:, 0] * self.wh[:, 1]
        self.offsets = torch.cat([torch.zeros(1, dtype=torch.long, device=device), torch.cumsum(counts, 0)])
        self.n_pixels = int(self.offsets[-1])
        self.bg_color, self.plain_outside = self._background_color()
        self._inside: torch.Tensor | None = None  # flat indices of the pixels inside the masks (made on first use)

    def _background_color(self) -> tuple[torch.Tensor | None, bool]:
        """Masked objects: the colour behind the object (median of the masked-out pixels), and whether the
        masked-out pixels show that one colour (DTU does not: a white table, and a dark lab above it in
        some views; fitting those to one colour fights the mask loss)."""
        from ..scene.backdrop import PLAIN_SHARE, PLAIN_TOL

        if self.mask is None or self.scene.kind != "object":
            return None, False
        out = self.rgb[~self.mask]
        if out.shape[0] == 0:
            return None, False
        sub = out[:: max(1, out.shape[0] // 200_000)].float() / 255.0
        med = sub.median(0).values.to(torch.float32)
        share = float(((sub - med).abs().max(-1).values <= PLAIN_TOL).float().mean())
        return med, share >= PLAIN_SHARE

    def sample(self, n: int, inside_share: float = 0.0, images: int = 0) -> dict:
        """n random training rays (CPU RNG, so runs are identical across devices' RNG differences).

        `inside_share` of them come from pixels inside the masks: where only those carry colour losses (DTU),
        uniform rays spend a third of the batch on the mask term alone. `images` > 0: the rays come from that
        many random images, an equal share each (a per-image depth alignment needs many rays per image)."""
        if images > 0:
            k = min(images, len(self.indices))
            pick = torch.randperm(len(self.indices))[:k]
            per = torch.full((k,), n // k, dtype=torch.long)
            per[: n - int(per.sum())] += 1
            img = torch.repeat_interleave(pick, per)
            off = self.offsets.cpu()
            counts = off[1:] - off[:-1]
            idx = off[img] + (torch.rand(n) * counts[img]).long().clamp_max(counts[img] - 1)
            return self.rays_for(idx.to(self.device))
        n_in = int(round(n * inside_share)) if self.mask is not None else 0
        idx = torch.randint(self.n_pixels, (n - n_in,))
        if n_in > 0:
            if self._inside is None:
                self._inside = torch.nonzero(self.mask.cpu(), as_tuple=True)[0]
            if len(self._inside):
                idx = torch.cat([self._inside[torch.randint(len(self._inside), (n_in,))], idx])
        return self.rays_for(idx.to(self.device))

    def rays_for(self, idx: torch.Tensor) -> dict:
        img = torch.searchsorted(self.offsets, idx, right=True) - 1
        local = idx - self.offsets[img]
        w = self.wh[img, 0]
        px = (local % w).to(torch.float32) + 0.5
        py = torch.div(local, w, rounding_mode="floor").to(torch.float32) + 0.5
        o, d = pixel_rays(self.intr[img], self.c2w[img], px, py)
        near, far = ray_bounds(self.scene.kind, o, d)
        out = {"o": o, "d": d, "near": near, "far": far, "image_ids": img, "rgb": self.rgb[idx].float() / 255.0,
               "px": px, "py": py}
        if self.mask is not None:
            out["mask"] = self.mask[idx]
        if self.depth is not None:  # z-depth, and the ray's cosine to the optical axis (distance -> z)
            out["depth"] = self.depth[idx]
            out["depth_cos"] = (d * self.c2w[img, :3, 2]).sum(-1)
        if self.normal is not None:
            out["normal"] = self.normal[idx]
        if self.backdrop is not None:
            out["backdrop"] = self.backdrop[idx]
        if self.plain is not None:
            out["plain"] = self.plain[idx]
        return out


def ray_bounds(kind: str, o: torch.Tensor, d: torch.Tensor):
    """Unit sphere for objects and outdoor foregrounds, [-1, 1]^3 box indoors."""
    if kind == "indoor":
        near, far, _ = near_far_box(o, d, 1.0)
    else:
        near, far, _ = near_far_sphere(o, d, 1.0)
    return near, far


def image_rays(scene, frame_index: int, device: torch.device, width: int = 0):
    """All rays of one frame (optionally downsampled to `width`), plus the (H, W) shape and GT image."""
    import cv2

    cam = scene.frames[frame_index].camera
    img = scene.load_image(frame_index)
    sx = 1.0
    if width and width < cam.width:
        sx = width / cam.width
        h = max(1, int(round(cam.height * sx)))
        img = cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)
    H, W = img.shape[:2]
    sy = H / cam.height
    intr = torch.tensor([[cam.fx * sx, cam.fy * sy, cam.cx * sx, cam.cy * sy]], dtype=torch.float32, device=device)
    c2w = torch.tensor(scene.normalization.c2w_normalized(cam.c2w), dtype=torch.float32, device=device)[None]
    yy, xx = torch.meshgrid(torch.arange(H, device=device), torch.arange(W, device=device), indexing="ij")
    px, py = xx.reshape(-1).float() + 0.5, yy.reshape(-1).float() + 0.5
    o, d = pixel_rays(intr.expand(px.shape[0], -1), c2w.expand(px.shape[0], -1, -1), px, py)
    near, far = ray_bounds(scene.kind, o, d)
    return {"o": o, "d": d, "near": near, "far": far}, (H, W), torch.from_numpy(img).to(device), c2w[0]
