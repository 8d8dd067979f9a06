"""`neudon bench nerf`: a plain radiance field (a density, no SDF) fitted to a scene on the SDF fit's budget.

Why: a held-out PSNR bar for a real capture only means something next to what a radiance field reaches on the
same photos. A density field has no surface constraint (no eikonal term, no scale bound), so on the same rays,
samples, grid, background model, schedule and held-out views it is the reference for an SDF's novel-view
PSNR where the photos cover the scene (on DTU it matches the SDF fit within 0.25 dB, examples/benchmarks.md).
Where the SDF fit trails it, the method is the limit; where the reference does no better, the capture is.
It reuses the run's data, proposal fields and background model (a `Trainer` on the same config) and replaces
the SDF and its losses with a nerfacto-style density: trunc-exp density from the hash grid, a colour head on
the grid's features and the view direction, MSE, the proposals' interlevel loss and Mip-NeRF 360's
distortion loss.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..fields.color import dir_enc_dim, frequency_encoding
from ..fields.grids import make_grid
from ..render.density import alpha_from_density
from ..render.renderer import background_colour, proposal_edges
from ..render.sampling import distortion_loss, interlevel_loss
from ..render.volume import weights_from_alpha
from ..method import schedules as S
from ..train.data import image_rays

DISTORTION = 0.002  # nerfacto's weight of the distortion loss on the final samples


class _TruncExp(torch.autograd.Function):
    """exp with its gradient taken at min(x, 15): a density's logit can grow without its gradient exploding."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.exp(x)

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        return g * torch.exp(x.clamp(max=15.0))


class DensityField(nn.Module):
    """Density and colour from one hash grid: sigma = exp(h_0 - 1), colour from h_1.. and the view direction
    (and the image's appearance code where the SDF run has them; the codes' mean at held-out views)."""

    def __init__(self, grid_cfg, impl: str, n_images: int, appearance_dim: int, hidden: int = 64,
                 dir_freq: int = 4, geo_feats: int = 15):
        super().__init__()
        self.grid = make_grid(grid_cfg, impl)
        self.dir_freq = dir_freq
        self.density = nn.Sequential(nn.Linear(self.grid.out_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1 + geo_feats))
        self.appearance = nn.Embedding(max(n_images, 1), appearance_dim) if appearance_dim > 0 else None
        if self.appearance is not None:
            nn.init.normal_(self.appearance.weight, 0.0, 1e-2)
        n_in = geo_feats + dir_enc_dim(dir_freq) + appearance_dim
        self.rgb = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 3))

    def forward(self, x: torch.Tensor, d: torch.Tensor, ids: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.density(self.grid(x))
        sigma = _TruncExp.apply(h[:, 0] - 1.0)
        parts = [h[:, 1:], frequency_encoding(d, self.dir_freq)]
        if self.appearance is not None:
            parts.append(self.appearance.weight.mean(0)[None].expand(x.shape[0], -1) if ids is None
                         else self.appearance(ids))
        return sigma, torch.sigmoid(self.rgb(torch.cat(parts, -1)))


def render(nerf: DensityField, fields, o, d, near, far, ids, cfg, training: bool, bg_color=None) -> dict:
    """Composite one ray batch: the SDF run's proposal fields place the samples, its background model fills
    what the density leaves."""
    R = o.shape[0]
    edges, prop_hist = proposal_edges(fields, o, d, near, far, training, cfg.proposal)
    mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
    S_ = mids.shape[1]
    x = (o[:, None] + d[:, None] * mids[..., None]).reshape(-1, 3)
    dirs = d[:, None].expand(R, S_, 3).reshape(-1, 3)
    pid = None if ids is None else ids[:, None].expand(R, S_).reshape(-1)
    sigma, rgb = nerf(x, dirs, pid)
    w, t_last = weights_from_alpha(alpha_from_density(sigma.reshape(R, S_), edges[:, 1:] - edges[:, :-1]))
    color = (w[..., None] * rgb.reshape(R, S_, 3)).sum(1)
    bg, bg_dist = background_colour(fields, o, d, far, training, cfg)
    if bg is None and bg_color is not None:
        bg = bg_color.expand(R, 3)
    if bg is not None:
        color = color + t_last[:, None] * bg
    out = {"rgb": color, "acc": w.sum(1)}
    if training:
        out["interlevel"] = sum(interlevel_loss(edges, w, e, wp) for e, wp in prop_hist) if prop_hist else None
        out["distortion"] = distortion_loss(edges, w)
        out["bg_distortion"] = bg_dist
    return out


@dataclass
class NerfResult:
    views: list[dict] = field(default_factory=list)  # per held-out view: frame, name, psnr (psnr_mask)
    psnr: float = float("nan")
    psnr_mask: float | None = None
    train_psnr: float = float("nan")  # mean batch PSNR over the last 5 % of the steps
    iters: int = 0
    s_per_it: float = 0.0
    wall_s: float = 0.0
    size: tuple[int, int] = (0, 0)
    background: str = ""
    pictures: list[np.ndarray] = field(default_factory=list)  # (photo | render) per held-out view, uint8


def fit_reference(scene, cfg, device: torch.device, on_step=None) -> NerfResult:
    """Fit the density field for cfg.train.iters steps on the SDF run's batches and score the held-out views."""
    from ..train.losses import mask_bce, psnr as batch_psnr
    from ..train.trainer import Trainer, _make_optimizer

    tr = Trainer(scene, cfg, device)  # the data, downscale, background, capacity and appearance of a fit
    fields = tr.fields
    app = cfg.model.appearance_dim if fields.color.appearance is not None else 0
    nerf = DensityField(cfg.grid, cfg.grid.impl, len(tr.data.indices), app, dir_freq=cfg.model.dir_freq).to(device)
    groups = [{"params": list(nerf.parameters()), "name": "fg"}]
    if fields.background is not None:
        groups.append({"params": list(fields.background.parameters()), "name": "bg"})
    if len(fields.proposals):
        groups.append({"params": list(fields.proposals.parameters()), "name": "prop"})
    opt = _make_optimizer(groups, cfg.schedule)
    lr_of = {"fg": S.fg_lr, "bg": S.bg_lr, "prop": S.proposal_lr}
    iters = cfg.train.iters
    switch = int(round(cfg.train.stage_switch * iters))
    tail: list[float] = []
    t0 = time.perf_counter()
    for step in range(iters):
        for g in opt.param_groups:
            g["lr"] = lr_of[g["name"]](cfg, step)
        n_rays = cfg.train.rays_stage2 if (step >= switch and cfg.train.rays_stage2 > 0) else cfg.train.rays
        b = tr.data.sample(n_rays, tr.mask_ray_share(), cfg.train.batch_images)
        out = render(nerf, fields, b["o"], b["d"], b["near"], b["far"], b["image_ids"], cfg, True, tr.data.bg_color)
        sel = b["mask"] if tr.rgb_in_mask else slice(None)
        loss = ((out["rgb"][sel] - b["rgb"][sel]) ** 2).mean() + DISTORTION * out["distortion"]
        if out["interlevel"] is not None:
            loss = loss + cfg.proposal.interlevel_weight * out["interlevel"]
        if out["bg_distortion"] is not None:
            loss = loss + cfg.loss.bg_distortion * out["bg_distortion"]
        if tr.data.mask is not None and cfg.loss.mask > 0:  # the SDF fit's silhouette term on the opacity
            loss = loss + cfg.loss.mask * mask_bce(out["acc"], b["mask"])
        opt.zero_grad(set_to_none=True)
        if torch.isfinite(loss):
            loss.backward()
            opt.step()
        if step >= iters - max(1, iters // 20):
            tail.append(batch_psnr(out["rgb"].detach()[sel], b["rgb"][sel]))
        if on_step is not None:
            on_step(step + 1, iters)
    wall = time.perf_counter() - t0
    res = NerfResult(iters=iters, s_per_it=wall / max(iters, 1), wall_s=wall,
                     train_psnr=float(np.mean(tail)) if tail else float("nan"),
                     background=tr.background_reason)
    res.views, res.pictures = _held_out(tr, nerf, fields, cfg, device)
    if res.views:
        res.psnr = float(np.mean([v["psnr"] for v in res.views]))
        masked = [v["psnr_mask"] for v in res.views if v.get("psnr_mask") is not None]
        res.psnr_mask = float(np.mean(masked)) if len(masked) == len(res.views) else None
        res.size = res.pictures[0].shape[1] // 2, res.pictures[0].shape[0]
    return res


@torch.no_grad()
def _held_out(tr, nerf, fields, cfg, device) -> tuple[list[dict], list[np.ndarray]]:
    """Every held-out view at the SDF evaluation's width (Trainer.evaluate), PSNR as it computes it."""
    from ..report.heldout_views import psnr

    nerf.eval()
    fields.eval()
    views, pics = [], []
    for i in tr.held_out(cfg.train.eval_views):
        rays, (H, W), gt, _ = image_rays(tr.scene, i, device, tr.eval_width(i))
        parts = []
        for a in range(0, rays["o"].shape[0], cfg.train.chunk):
            sl = slice(a, a + cfg.train.chunk)
            parts.append(render(nerf, fields, rays["o"][sl], rays["d"][sl], rays["near"][sl], rays["far"][sl], None,
                                cfg, False, tr.data.bg_color)["rgb"])
        img = torch.cat(parts).reshape(H, W, 3).clamp(0, 1).cpu().numpy()
        g = gt.cpu().numpy()
        v = {"frame": i, "name": Path(tr.scene.frames[i].file).name, "psnr": psnr(img, g)}
        m = tr.view_mask(i, (H, W))
        if m is not None and m.any():
            v["psnr_mask"] = psnr(img, g, m)
        views.append(v)
        pics.append((np.concatenate([g, img], 1) * 255).round().astype(np.uint8))
    return views, pics


def stack_pictures(pictures: list[np.ndarray]) -> np.ndarray:
    """One (photo | render) row per view, rows padded black to the widest (SfM gives each image its own size)."""
    w = max(p.shape[1] for p in pictures)
    return np.concatenate([np.pad(p, ((0, 0), (0, w - p.shape[1]), (0, 0))) for p in pictures], 0)
