"""The training loop of one run: both stages, schedules, losses, NaN guard, checkpoints, previews, log."""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from .. import runs
from ..atomic import sweep_stale, write_json, write_text
from ..device import pick_device
from ..errors import InputError, TrainingError
from ..fields.fieldset import FieldSet
from ..fields.grad_merge import merged_table_grads
from ..progress import console, make_progress
from ..render.renderer import RenderOutput, RenderState, render_rays
from ..scene.model import Scene
from . import losses as L
from ..method import schedules as S
from .appearance import describe as describe_appearance, resolve_appearance
from .backgrounds import resolve_background
from .capacity import describe as describe_capacity, resolve_capacity
from .health import HealthCheck
from .manhattan import manhattan_prior
from .multiview import MultiViewTerms, surface_crossing
from ..checkpoint import check_same_config, load_checkpoint, save_checkpoint, set_rng_state
from ..method.config import Config
from .data import RaySource, image_rays
from ..method.stages import stage_at, stage_settings


@dataclass
class FitResult:
    run_dir: Path
    step: int
    status: str  # done | stopped | interrupted
    wall_s: float
    s_per_it: float
    psnr_test: float | None = None
    last: dict[str, float] = field(default_factory=dict)
    psnr_mask: float | None = None  # held-out PSNR inside the masks (masked scenes)
    warnings: list[str] = field(default_factory=list)


def check_priors(cfg: Config, scene: Scene) -> tuple[str, ...]:
    """The priors a config asks for, refused in one line when the scene lacks them."""
    from ..errors import ConfigError

    used: list[str] = []
    if cfg.loss.depth > 0:
        if not scene.has_depth("train"):
            raise ConfigError(f"{scene.path}: depth priors (fit --priors depth, preset monosdf) need a depth map per "
                              "training image; this scene has none (prepare keeps transforms.json depth_file_path)")
        used.append("depth")
    if cfg.loss.normal > 0:  # from the depth maps' local planes (no reader keeps predicted normal maps yet)
        if not scene.has_depth("train"):
            raise ConfigError(f"{scene.path}: normal priors are taken from the depth maps (their local planes); this "
                              "scene has none (prepare keeps transforms.json depth_file_path)")
        used.append("normal")
    return tuple(used)


class Trainer:
    """Holds the fields, optimiser and data of one run; `step()` does one iteration."""

    def __init__(self, scene: Scene, cfg: Config, device: torch.device):
        self.full_scene = scene
        scene = scene.downscaled(downscale_factor(cfg, scene))
        self.scene, self.cfg, self.device = scene, cfg, device
        self.background_reason = resolve_background(cfg, scene)
        self.appearance_reason = resolve_appearance(cfg, scene) or "as in the run's config"
        self.capacity_reason = resolve_capacity(cfg, scene) or "as in the run's config"
        torch.manual_seed(cfg.train.seed)
        self.priors = check_priors(cfg, scene)
        self.data = RaySource(scene, device, depth="depth" in self.priors, normal="normal" in self.priors,
                              backdrop=cfg.loss.backdrop > 0 and cfg.render.background == "constant" and not scene.has_masks(),
                              plain=cfg.loss.manhattan > 0 or cfg.loss.bias_textured)
        self.manhattan = None
        self.manhattan_note = ""
        self.init_note = ""
        if cfg.loss.manhattan > 0:
            self.manhattan, self.manhattan_note = manhattan_prior(cfg, scene, device)
        self.multiview = None
        if cfg.loss.points > 0 or cfg.loss.ncc > 0 or cfg.loss.warp > 0:
            self.multiview = MultiViewTerms(cfg, scene, self.data, device)
        centers = scene.normalization.to_normalized(scene.camera_centers())
        self.fields = FieldSet(cfg, len(self.data.indices), scene.kind, centers,
                               final_var_cap=S.var_cap(cfg, cfg.train.iters)).to(device)
        f = self.fields
        fg = [*f.geometry.parameters(), *f.color.parameters(), *f.scale.parameters()]
        if f.uncertainty is not None:
            fg += list(f.uncertainty.parameters())
        if f.noise is not None:
            fg += list(f.noise.parameters())
        groups = [{"params": fg, "name": "fg"}]
        if f.background is not None:
            groups.append({"params": list(f.background.parameters()), "name": "bg"})
        if len(f.proposals):
            groups.append({"params": list(f.proposals.parameters()), "name": "prop"})
        sc = cfg.schedule
        self.optimizer = _make_optimizer(groups, sc)
        self.stage = 0
        self.step_i = 0
        self.nan_run = 0
        self.last_eval: dict[str, float] = {}
        rr = cfg.loss.rgb_region
        self.rgb_in_mask = self.data.mask is not None and (rr == "mask" or (rr == "auto" and not self.data.plain_outside))

    @classmethod
    def from_run(cls, run_dir: str | Path, device: str | None = None) -> "Trainer":
        """A Trainer holding a run's last checkpoint, at its stage, for rendering whole images."""
        from ..checkpoint import load_fields

        fields, cfg, scene, ck = load_fields(run_dir, device)
        dev = next(fields.parameters()).device if device is None else pick_device(device)
        trainer = cls(scene, cfg, dev)
        trainer.fields.load_state_dict(fields.state_dict())
        trainer.fields.eval()
        trainer.step_i = int(ck["step"])
        trainer.apply_stage(stage_at(cfg, trainer.step_i))
        return trainer

    def initialise_shape(self) -> None:
        """A new run's starting shape where the config asks for more than the geometric init (rooms: the box the
        photos' lines outline, train/room_init.py); a resumed run takes its checkpoint's instead."""
        if self.scene.kind != "indoor" or self.cfg.model.indoor_init != "box":
            return
        from ..fields.fieldset import init_radius
        from .room_init import fit_to_box, room_init

        centers = self.scene.normalization.to_normalized(self.scene.camera_centers())
        box, note = room_init(self.scene, init_radius(self.cfg.model, torch.as_tensor(centers)))
        if box is not None:
            err = fit_to_box(self.fields.geometry, box, self.device, seed=self.cfg.train.seed)
            note += f"; fitted within {err:.4f}"
        self.init_note = note

    # ---- stage and schedules ---------------------------------------------------------------------
    def apply_stage(self, stage: int) -> None:
        if stage == self.stage:
            return
        self.stage = stage
        if stage_settings(self.cfg, stage).uncertainty_frozen:
            self.fields.freeze_uncertainty()
        elif self.fields.uncertainty is not None:
            self.fields.uncertainty.requires_grad_(True)

    def mask_ray_share(self) -> float:
        """Share of a batch's rays drawn inside the masks: only where the colour loss keeps to them."""
        return self.cfg.train.mask_rays if self.rgb_in_mask else 0.0

    def render_state(self, step: int, training: bool = True) -> RenderState:
        cfg = self.cfg
        set_ = stage_settings(cfg, stage_at(cfg, step))
        fixed = 0.0
        if cfg.train.num_step_mode == "voxel":
            n = S.active_levels(cfg, step)
            fixed = max(2.0 / (cfg.grid.base_res * S.grid_growth(cfg) ** (n - 1)), cfg.train.num_step_min)
        return RenderState(
            stage=stage_at(cfg, step), density=set_.density, grad_mode=set_.grad_mode,
            s_bound=S.s_bound(cfg, step), mc=training and set_.nll > 0, training=training,
            num_step_max=cfg.train.num_step_max, num_step_min=cfg.train.num_step_min, num_step_fixed=fixed,
            laplacian=training and cfg.loss.curvature > 0 and set_.grad_mode == "numerical",
            fprime_min=cfg.render.fprime_min, n_mc=cfg.render.n_mc, s_learned=cfg.schedule.s_learned,
            num_taps=cfg.train.num_taps, var_cap=S.var_cap(cfg, step))

    def set_lrs(self, step: int) -> dict[str, float]:
        lrs = {"fg": S.fg_lr(self.cfg, step), "bg": S.bg_lr(self.cfg, step), "prop": S.proposal_lr(self.cfg, step)}
        for g in self.optimizer.param_groups:
            g["lr"] = lrs[g["name"]]
        return {k: v for k, v in lrs.items() if any(g["name"] == k for g in self.optimizer.param_groups)}

    # ---- one iteration ----------------------------------------------------------------------------
    def losses(self, batch: dict, out: RenderOutput, step: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        cfg, lc = self.cfg, self.cfg.loss
        st = stage_settings(cfg, stage_at(cfg, step))
        parts: dict[str, tuple[float, torch.Tensor]] = {}
        sel = batch["mask"] if self.rgb_in_mask else None  # NeuS: colour only where the mask says object
        pred, gt = (out.rgb, batch["rgb"]) if sel is None else (out.rgb[sel], batch["rgb"][sel])
        parts["rgb"] = (lc.rgb, L.rgb_l1(pred, gt) if gt.shape[0] else out.rgb.sum() * 0.0)
        var = out.var
        w_adapt = None
        if st.adaptive and var is not None:
            w_adapt = L.adaptive_weights(var, lc.mu, lc.eta, lc.k, lc.tau)
        parts["eikonal"] = (lc.eikonal, L.eikonal(out.grad, w_adapt))
        if st.nll > 0 and out.rgb_var is not None and gt.shape[0]:
            pick = (lambda t: t) if sel is None else (lambda t: t[sel])  # noqa: E731
            var_c = pick(out.rgb_var)
            if self.fields.noise is not None:  # ours: the image's noise floor beside the draws' spread
                var_c = var_c + self.fields.noise(pick(batch["image_ids"]))
            parts["nll"] = (st.nll, L.beta_nll(pred, gt, var_c, lc.nll_gamma, lc.nll_eps))
            if lc.ambiguity > 0 and out.colour_sensitivity is not None:
                parts["ambiguity"] = (lc.ambiguity, L.ambiguity(pick(out.ray_log_var), pred.detach(), gt,
                                                                 pick(out.colour_sensitivity), lc.ambiguity_floor,
                                                                 S.var_cap(cfg, step)))
        o, d = batch["o"], batch["d"]
        valid = batch["mask"] if "mask" in batch else None
        if st.bias:
            wb = S.bias_weight(cfg, step, self.scene.kind)
            if wb > 0:
                t_star = out.t_median if lc.bias_t == "median" else out.t_star.detach()
                xb = o + d * (t_star + lc.bias_eps)[:, None]
                fb = self.fields.geometry.sdf(xb)
                if valid is None and self.scene.kind == "object":
                    valid = out.acc.detach() > 0.5
                if lc.bias_near_skip > 0:  # a weight peak at the near bound: solid behind it engulfs the camera
                    past = t_star > batch["near"].reshape(t_star.shape) + lc.bias_near_skip
                    valid = past if valid is None else valid & past
                if lc.bias_textured:  # where nothing photometric resists it, the term only drags surfaces forward
                    valid = ~batch["plain"] if valid is None else valid & ~batch["plain"]
                fb = fb[valid] if valid is not None else fb
                if fb.numel():
                    parts["bias"] = (wb, L.bias_correction(fb))
        if st.smooth > 0:
            parts["smooth"] = (st.smooth, self._smoothness(o, d, out, st.adaptive))
        if st.lipschitz > 0:
            parts["lipschitz"] = (st.lipschitz, self.fields.color.lipschitz_loss())
        if out.interlevel is not None:
            parts["interlevel"] = (cfg.proposal.interlevel_weight, out.interlevel)
        if out.bg_distortion is not None:
            parts["bg_distortion"] = (lc.bg_distortion, out.bg_distortion)
        if lc.curvature > 0 and out.laplacian is not None:
            parts["curvature"] = (S.curvature_weight(cfg, step), L.curvature(out.laplacian))
        if lc.depth > 0 and "depth" in batch:
            ok = batch["depth"] > 0
            dist = out.depth
            if lc.depth_at == "crossing":  # the zero level itself, not the weights' mean (off it by ~0.35 s)
                dist, has = surface_crossing(out.f.reshape(out.weights.shape), out.mids)
                ok = ok & has
            if ok.sum() >= 3:
                ids = batch["image_ids"][ok]
                z = dist[ok] * batch["depth_cos"][ok]  # distance along the ray -> z-depth
                parts["depth"] = (lc.depth, L.depth_prior(z, batch["depth"][ok], ids, len(self.data.indices),
                                                          lc.depth_align, lc.depth_target_scale))
        if lc.normal > 0 and "normal" in batch:
            ok = batch["normal"].abs().sum(-1) > 0.5
            if lc.depth > 0 and "depth" in batch:
                ok = ok & (batch["depth"] > 0)
            if ok.sum() >= 3:  # MonoSDF's L1 + angular term on the rendered (weights' mean) normal
                parts["normal"] = (lc.normal, L.normal_prior(out.normal[ok], batch["normal"][ok]))
        if self.multiview is not None:
            parts.update(self.multiview.parts(self.fields, batch, out, step))
        if self.manhattan is not None and step >= lc.manhattan_from * cfg.train.iters:
            v = self.manhattan.loss(out.normal, batch["plain"] & (out.acc.detach() > 0.5), lc.manhattan_form)
            if v is not None:
                parts["manhattan"] = (lc.manhattan, v)
        if lc.backdrop > 0 and "backdrop" in batch and bool(batch["backdrop"].any()):
            parts["backdrop"] = (lc.backdrop, L.free_space(out.acc[batch["backdrop"]]))
        if lc.mask > 0 and "mask" in batch:
            if lc.mask_kind == "sdf":
                f_rays = out.f.reshape(out.weights.shape)
                parts["mask"] = (lc.mask, L.mask_sdf_bce(f_rays, batch["mask"], S.scale_ref(cfg, step)))
            else:
                parts["mask"] = (lc.mask, L.mask_bce(out.acc, batch["mask"]))
        total = sum(w * v for w, v in parts.values())
        return total, {k: v for k, (_, v) in parts.items()}

    def _smoothness(self, o, d, out, adaptive: bool) -> torch.Tensor:
        """Eq. 11 at the ray surface points (argmax of the weights), analytic normals."""
        lc = self.cfg.loss
        x = (o + d * out.t_star.detach()[:, None]).detach()
        if x.shape[0] > lc.smooth_points:
            x = x[torch.randperm(x.shape[0], device=x.device)[: lc.smooth_points]]
        geo = self.fields.geometry
        with torch.no_grad():  # the tangent needs the normal first; one lookup with gradient then takes both
            # points, as two would sum two table gradients (fields/geometry.forward_numerical)
            tang = F.normalize(torch.cross(F.normalize(geo.forward_with_grad(x)[3], dim=-1), torch.randn_like(x),
                                           dim=-1), dim=-1)
        n = x.shape[0]
        _, _, feats_all, g_all = geo.forward_with_grad(torch.cat([x, x + lc.smooth_eps * tang]))
        feats, g0, g1 = feats_all[:n], g_all[:n], g_all[n:]
        n0 = F.normalize(g0, dim=-1)
        w = None
        if adaptive and self.fields.uncertainty is not None and out.var is not None:
            with torch.no_grad():
                v = self.fields.variance(x, feats, S.var_cap(self.cfg, self.step_i))
            w = L.adaptive_weights(v, lc.mu, lc.eta, lc.k, lc.tau, ref=out.var)
        return L.smoothness(n0, F.normalize(g1, dim=-1), w, lc.smooth_form)

    def step(self) -> dict[str, Any]:
        """One iteration at self.step_i; returns scalars for the log (skipped=True on NaN/inf)."""
        step = self.step_i
        cfg = self.cfg
        self.apply_stage(stage_at(cfg, step))
        lrs = self.set_lrs(step)
        if cfg.schedule.coarse_to_fine and hasattr(self.fields.geometry.grid, "level_mask"):
            self.fields.geometry.grid.level_mask(S.active_levels(cfg, step))
        n_rays = cfg.train.rays_stage2 if (self.stage == 2 and cfg.train.rays_stage2 > 0) else cfg.train.rays
        batch = self.data.sample(n_rays, self.mask_ray_share(), cfg.train.batch_images)
        st = self.render_state(step)
        with merged_table_grads(self.fields):  # the render, bias and smoothness calls: one table gradient
            out = render_rays(self.fields, batch["o"], batch["d"], batch["near"], batch["far"], batch["image_ids"],
                              st, cfg, self.data.bg_color)
            total, parts = self.losses(batch, out, step)
            self.optimizer.zero_grad(set_to_none=True)
            ok = bool(torch.isfinite(total))
            if ok:
                total.backward()
        ok = ok and _grads_finite(self.optimizer)
        rec: dict[str, Any] = {"step": step + 1, "stage": self.stage}
        if not ok:
            self.optimizer.zero_grad(set_to_none=True)
            self.nan_run += 1
            rec["skipped"] = True
        else:
            self.optimizer.step()
            self.nan_run = 0
            with torch.no_grad():
                sel = batch["mask"] if self.rgb_in_mask else slice(None)
                rec["psnr"] = L.psnr(out.rgb.detach()[sel], batch["rgb"][sel])
        rec["loss"] = float(total.detach())
        rec.update({k: float(v.detach()) for k, v in parts.items()})
        rec.update({f"lr_{k}": v for k, v in lrs.items()})
        rec["s_bound"] = st.s_bound if math.isfinite(st.s_bound) else None
        rec["s_mean"] = float(out.scale.detach().mean())
        if out.mc_share is not None:
            rec["mc_share"] = float(out.mc_share)  # share of samples with per-draw Monte Carlo colours
        if out.s_free is not None:
            rec["s_free"] = float(out.s_free)  # share of samples with s_u below the bound (phi_s has gradient)
        rec["acc_mean"] = float(out.acc.detach().mean())
        if st.var_cap > 0 and out.var is not None:
            rec["var_cap"] = st.var_cap
            rec["var_raw_mean"] = float(out.var_raw_mean)
        if out.var is not None:
            rec["var_mean"] = float(out.var.detach().mean())
        if self.fields.noise is not None:
            rec["noise_sigma"] = float(self.fields.noise(None).detach().sqrt())  # the images' mean learned noise (ours)
        self.step_i += 1
        return rec

    # ---- whole images ----------------------------------------------------------------------------
    @torch.no_grad()
    def render_image(self, frame_index: int, width: int = 0, on_chunk=None) -> dict[str, np.ndarray]:
        """RGB, depth, normal, SDF-variance and scale maps of one frame (mean appearance embedding);
        `on_chunk(done, total)` after each chunk of rays (a progress bar)."""
        rays, (H, W), gt, c2w = image_rays(self.scene, frame_index, self.device, width)
        st = self.render_state(self.step_i, training=False)
        keys = ("rgb", "depth", "normal", "acc", "var_map", "scale_map")
        acc: dict[str, list] = {k: [] for k in keys}
        n = rays["o"].shape[0]
        for i in range(0, n, self.cfg.train.chunk):
            sl = slice(i, i + self.cfg.train.chunk)
            out = render_rays(self.fields, rays["o"][sl], rays["d"][sl], rays["near"][sl], rays["far"][sl], None, st,
                              self.cfg, self.data.bg_color)
            for k in keys:
                if getattr(out, k) is not None:
                    acc[k].append(getattr(out, k))
            if on_chunk is not None:
                on_chunk(min(n, i + self.cfg.train.chunk), n)
        res = {k: torch.cat(v).reshape(H, W, -1).squeeze(-1).cpu().numpy() for k, v in acc.items() if v}
        # normals in camera axes read better (x right, y down, z forward)
        nrm = torch.from_numpy(res["normal"]).to(self.device).reshape(-1, 3) @ c2w[:3, :3]
        res["normal_cam"] = nrm.reshape(H, W, 3).cpu().numpy()
        res["gt"] = gt.cpu().numpy()
        return res

    def eval_width(self, frame_index: int) -> int:
        """Render width that keeps the long side within train.eval_max_side (0: the camera's own size)."""
        cap = self.cfg.train.eval_max_side
        cam = self.scene.frames[frame_index].camera
        if cap > 0 and max(cam.width, cam.height) > cap:
            return max(1, int(round(cam.width * cap / max(cam.width, cam.height))))
        return 0

    def held_out(self, n_views: int = 0) -> list[int]:
        """The held-out frames: all of them, or `n_views` spread evenly over them."""
        test = self.scene.split_indices("test")
        if 0 < n_views < len(test):
            return [test[int(round(i))] for i in np.linspace(0, len(test) - 1, n_views)]
        return test

    def view_mask(self, frame_index: int, shape: tuple[int, ...]) -> np.ndarray | None:
        """The frame's mask at a render's (H, W) (nearest neighbour), or None."""
        m = self.scene.load_mask(frame_index)
        if m is not None and m.shape != tuple(shape):
            import cv2

            m = cv2.resize(m.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST) > 0
        return m

    def evaluate(self, n_views: int, width: int = 0, progress: bool = False) -> float | None:
        """Mean held-out PSNR; `width` 0 keeps the long side within train.eval_max_side (12 MP photos at full
        size take many minutes per view on a CPU; the cpu profile trains below that size anyway)."""
        pick = self.held_out(n_views) if n_views > 0 else []
        if not pick:
            return None
        width = width or self.eval_width(pick[0])
        rng = torch.get_rng_state()
        mses, mses_mask = [], []
        bar = make_progress(transient=True) if progress else None
        task = None
        if bar is not None:  # full-size held-out views take minutes on a CPU: say so
            bar.start()
            task = bar.add_task(f"held-out views ({len(pick)})", total=len(pick), status="")
        try:
            for k, i in enumerate(pick):
                r = self.render_image(i, width, None if bar is None else
                                      (lambda d, t, k=k: bar.update(task, completed=k + d / t)))
                se = ((np.clip(r["rgb"], 0, 1) - r["gt"]) ** 2).mean(-1)
                mses.append(float(se.mean()))
                m = self.view_mask(i, se.shape)
                if m is not None and m.any():
                    mses_mask.append(float(se[m].mean()))
        finally:
            if bar is not None:
                bar.stop()
        torch.set_rng_state(rng)
        to_db = lambda ms: float(np.mean([-10 * math.log10(max(v, 1e-12)) for v in ms]))  # noqa: E731
        self.last_eval = {"psnr": to_db(mses)}
        if mses_mask and len(mses_mask) == len(mses):
            self.last_eval["psnr_mask"] = to_db(mses_mask)  # inside the masks: what the method reconstructs
        return self.last_eval["psnr"]

    def state_extra(self) -> dict[str, Any]:
        extra: dict[str, Any] = {"nan_run": self.nan_run}
        if self.manhattan is not None:  # the self-refined axes: a resume must go on from them
            extra["manhattan_axes"] = self.manhattan.axes.cpu().tolist()
        return extra


def downscale_factor(cfg: Config, scene: Scene) -> int:
    """train.downscale, or the smallest integer factor that brings the longest side within train.max_side."""
    if cfg.train.downscale > 0:
        return int(cfg.train.downscale)
    if cfg.train.max_side <= 0:
        return 1
    longest = max(max(f.camera.width, f.camera.height) for f in scene.frames)
    return max(1, math.ceil(longest / cfg.train.max_side))


def resolve_for_scene(cfg: Config, scene: Scene) -> tuple[str, str, str]:
    """Settle the config's scene-dependent choices in place, as a run's config.json holds them: the background
    model, the appearance model and the capacity tier (at the training image size); -> the three reasons."""
    return (resolve_background(cfg, scene), resolve_appearance(cfg, scene),
            resolve_capacity(cfg, scene.downscaled(downscale_factor(cfg, scene))))


def _make_optimizer(groups, sc) -> torch.optim.Optimizer:
    """LazyAdamW (sparse hash-grid rows updated lazily, dense params exactly AdamW) when present."""
    try:
        from ..optim import LazyAdamW
    except ImportError:
        return torch.optim.AdamW(groups, lr=sc.lr, betas=tuple(sc.betas), eps=1e-15, weight_decay=sc.weight_decay)
    return LazyAdamW(groups, lr=sc.lr, betas=tuple(sc.betas), eps=1e-15, weight_decay=sc.weight_decay)


def _grads_finite(opt: torch.optim.Optimizer) -> bool:
    """Whether every gradient is finite, by each one's min and max (NaN propagates through both): one pass
    without a boolean copy, 0.5 ms against 3.4 ms for isfinite().all() on the cpu profile's ~1M values."""
    ends = []
    for g in opt.param_groups:
        for p in g["params"]:
            if p.grad is None:
                continue
            v = p.grad._values() if p.grad.is_sparse else p.grad
            if v.numel():
                ends.extend(torch.aminmax(v))
    return bool(torch.isfinite(torch.stack(ends)).all()) if ends else True


# ---- the run folder ---------------------------------------------------------------------------------

class _Interrupt:
    """Ctrl-C or SIGTERM sets a flag; the loop stops after the current step, so the checkpoint is a clean state.

    SIGTERM too: `docker stop`, Slurm pre-emption and `timeout` send it, and a run they stop must resume."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.hit = False
        self._old: dict[int, object] = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                if self.hit:  # a second signal: stop now
                    raise KeyboardInterrupt
                self.hit = True

            for sig in self.SIGNALS:
                self._old[sig] = signal.getsignal(sig)
                signal.signal(sig, handler)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def scene_hash(scene: Scene) -> str:
    """sha256 of scene.json: a resumed run must continue on the cameras and images it started with."""
    import hashlib

    return hashlib.sha256(scene.path.read_bytes()).hexdigest()


def _check_same_scene(run_dir: Path, info: dict, scene: Scene) -> None:
    """Refuse to resume on another scene (the same view count would otherwise train on, silently)."""
    want = info.get("scene_sha256")
    if want is not None and want != scene_hash(scene):
        raise InputError(f"{run_dir}: this run was trained on another scene ({info.get('scene')}); "
                         f"{scene.path} differs; resume with that scene or start a new run folder")
    if want is None and info.get("scene") and Path(info["scene"]).resolve() != Path(scene.root).resolve():
        raise InputError(f"{run_dir}: this run was trained on {info['scene']}, not {scene.root}; resume with that scene")


RUN_ENTRIES = {runs.CONFIG, runs.RUN_INFO, runs.LOG, runs.CHECKPOINTS, runs.PREVIEWS, runs.TENSORBOARD}


def _check_no_other_run(run_dir: Path, scene_root: Path) -> None:
    """A new run never overwrites another run's log and config, nor writes into the scene or a folder of
    other files; a start that died before its first checkpoint (run.json at step 0) may be restarted in place."""
    r, sc = run_dir.resolve(), scene_root.resolve()
    if r == sc or sc.is_relative_to(r):
        raise InputError(f"{run_dir}: the run folder would hold the scene {scene_root}; choose another folder")
    if run_dir.is_dir():
        entries = {p.name for p in run_dir.iterdir() if not p.name.startswith((".", "bench-"))}  # bench's own notes
        if entries and not entries & RUN_ENTRIES:
            raise InputError(f"{run_dir}: folder is not empty and holds no neudon run; choose a new folder")
    present = [n for n in (runs.CONFIG, runs.LOG) if (run_dir / n).is_file()]
    if not present:
        return
    try:
        step = int(runs.read_run_info(run_dir).get("step", 1))
    except (InputError, TypeError, ValueError):
        step = 1
    if step > 0:
        raise InputError(f"{run_dir}: folder holds another run's {' and '.join(present)}; choose another folder")


def _write_info(run_dir: Path, scene: Scene, cfg: Config, step: int, status: str, **extra) -> None:
    info = {"scene": str(Path(scene.root).resolve()), "scene_sha256": scene_hash(scene), "preset": cfg.preset,
            "profile": cfg.profile, "step": step, "iters": cfg.train.iters, "status": status, **extra}
    from ..method.config import used_priors

    priors = used_priors(cfg)
    if priors:
        info["priors"] = list(priors)  # not an RGB-only result: bench tables say so
    write_json(run_dir / runs.RUN_INFO, info)


def _trim_log(run_dir: Path, step: int) -> None:
    if not (run_dir / runs.LOG).is_file():
        return
    keep = [line for line, rec in runs.read_log(run_dir)
            if isinstance(rec.get("step", 0), (int, float)) and rec.get("step", 0) <= step]
    write_text(run_dir / runs.LOG, "".join(k + "\n" for k in keep))


def extended_config(saved: Config, step: int, iters: int) -> Config:
    """A run's config lengthened to `iters` from `step` on (fit --resume --iters N on a finished run).

    Every schedule is a fraction of the run, so it now runs on the new length; the stage switch alone keeps
    its absolute step, so a run already in stage 2 never goes back to stage 1 (phi_u stays frozen)."""
    from ..errors import ConfigError

    if iters <= step:
        raise ConfigError(f"--iters {iters}: the run is already at step {step}; extend it to more iterations")
    cfg = Config.from_dict(saved.to_dict())
    switch = saved.train.stage_switch * saved.train.iters
    cfg.train.iters = int(iters)
    if saved.train.stage_switch < 1.0:
        cfg.train.stage_switch = switch / iters
    return cfg


def run_hint(kind: str, cfg: Config, priors: bool) -> str | None:
    """A preset that does not fit the scene (rooms without the indoor preset; the room preset elsewhere)."""
    if kind == "indoor" and cfg.loss.manhattan <= 0 and not priors:
        return ("a room without depth priors: `--preset manhattan` (ours) holds its plain walls and ceiling "
                "(examples/benchmarks.md, issue 17)")
    if kind != "indoor" and (cfg.loss.manhattan > 0 or cfg.model.indoor_init != "sphere"
                             or cfg.render.indoor_far != "black"):
        return (f"the Manhattan prior and the room's box start and far colour are for rooms (this scene is {kind}): "
                "plain surfaces' normals are pulled to three axes, the box and far colour do nothing here")
    return None


def fit(scene_dir: str | Path, run_dir: str | Path, config: Config | None = None, resume: bool = False,
        stop_at: int | None = None, device: str | None = None, show_progress: bool = True,
        on_start=None, extend_to: int | None = None, tensorboard: bool = True) -> FitResult:
    """Train (or resume) one run. `stop_at` ends after that step with a checkpoint (status 'stopped');
    `extend_to` (with resume) lengthens the run to that many iterations (`extended_config`); `tensorboard`
    writes RUN/tensorboard/ beside log.jsonl (train.monitor)."""
    from .monitor import TensorBoardLog
    from .previews import save_preview

    run_dir = Path(run_dir)
    dev = pick_device(device)
    ck = None
    scene = Scene.load(scene_dir)
    prev_info: dict = {}
    if resume:
        runs.check_run(run_dir)
        try:
            prev_info = runs.read_run_info(run_dir)
        except InputError:
            prev_info = {}
        saved = Config.load(run_dir / runs.CONFIG)
        cfg = saved if config is None else config
        _check_same_scene(run_dir, prev_info, scene)
    else:
        if config is None:
            raise InputError("fit: a config is needed for a new run")
        cfg = config
        if runs.checkpoint_path(run_dir).is_file():
            raise InputError(f"{run_dir}: run folder already has a checkpoint (pass --resume, or choose another folder)")
        _check_no_other_run(run_dir, Path(scene.root))
    # before the config check: a saved run's config is resolved
    bg_reason, app_reason, cap_reason = resolve_for_scene(cfg, scene)
    extended = None
    if resume:
        ck = load_checkpoint(runs.checkpoint_path(run_dir))
        check_same_config(runs.checkpoint_path(run_dir), ck, cfg)
        if extend_to is not None and extend_to != cfg.train.iters:
            extended = (cfg.train.iters, int(extend_to))
            cfg = extended_config(cfg, int(ck["step"]), int(extend_to))
    trainer = Trainer(scene, cfg, dev)
    trainer.background_reason = bg_reason or "as in the run's config"
    trainer.appearance_reason = app_reason or "as in the run's config"
    trainer.capacity_reason = cap_reason or "as in the run's config"
    if ck is None:
        trainer.initialise_shape()
    if ck is not None:
        try:
            trainer.fields.load_state_dict(ck["fields"])
            trainer.optimizer.load_state_dict(ck["optimizer"])
        except (RuntimeError, ValueError, KeyError) as e:
            raise InputError(f"{runs.checkpoint_path(run_dir)}: checkpoint does not fit this scene/config ({(str(e).splitlines() or [type(e).__name__])[0][:120]})") from None
        trainer.step_i = int(ck["step"])
        axes = (ck.get("extra") or {}).get("manhattan_axes")
        if trainer.manhattan is not None and axes is not None:
            trainer.manhattan.axes = torch.tensor(axes, dtype=torch.float32, device=dev)
        trainer.apply_stage(stage_at(cfg, trainer.step_i))
        set_rng_state(ck["rng"])
        ck = None  # a second copy of the model and the optimiser state, held for the whole run otherwise
        _trim_log(run_dir, trainer.step_i)
    run_dir.mkdir(parents=True, exist_ok=True)
    for folder in (run_dir, runs.checkpoint_path(run_dir).parent):  # a kill -9 mid-write leaves its temp file
        sweep_stale(folder)
    write_json(run_dir / runs.CONFIG, cfg.to_dict())
    end = cfg.train.iters if stop_at is None else min(cfg.train.iters, stop_at)
    tc = cfg.train
    ckpt = runs.checkpoint_path(run_dir)
    preview_frame = (scene.split_indices("test") or scene.split_indices("train"))[0]

    def save(status: str, **extra) -> None:
        save_checkpoint(ckpt, trainer.fields, trainer.optimizer, trainer.step_i, cfg, trainer.state_extra())
        _write_info(run_dir, scene, cfg, trainer.step_i, status, **extra)

    _write_info(run_dir, scene, cfg, trainer.step_i, "running", device=str(dev))
    if on_start is not None:
        c0, c1 = scene.frames[0].camera, trainer.scene.frames[0].camera
        images = f"{c0.width}x{c0.height}" + (f" -> {c1.width}x{c1.height} (downscale {trainer.scene.downscale})"
                                             if trainer.scene.downscale > 1 else "")
        info = {"background": trainer.background_reason, "images": images, "priors": list(trainer.priors),
                "appearance": f"{describe_appearance(cfg)} ({trainer.appearance_reason})",
                "capacity": f"{describe_capacity(cfg)}: {trainer.capacity_reason}"}
        if not tensorboard:
            info["monitor"] = "TensorBoard off (--no-tensorboard)"
        if extended is not None:
            info["extended"] = (f"extended from {extended[0]} to {extended[1]} iterations at step {trainer.step_i}: the "
                                f"schedules now run on {extended[1]} (the stage switch stays at step "
                                f"{round(cfg.train.stage_switch * cfg.train.iters)})")
        if trainer.multiview is not None:
            terms = [n for n, w in (("sparse-point SDF", cfg.loss.points), ("NCC at the zero crossing", cfg.loss.ncc),
                                    ("patch warping", cfg.loss.warp)) if w > 0]
            info["multiview"] = ", ".join(terms) + (f"; {trainer.multiview.points_note}" if trainer.multiview.points_note else "")
        if trainer.manhattan_note:
            info["manhattan"] = trainer.manhattan_note
        if trainer.init_note:
            info["init"] = trainer.init_note
        hint = run_hint(scene.kind, cfg, bool(trainer.priors))
        if hint:
            info["hint"] = hint
        if trainer.data.mask is not None:
            info["masks"] = (f"colour loss inside the masks only (the masked-out pixels are not one colour), "
                             f"{trainer.mask_ray_share():.0%} of the rays drawn inside them"
                             if trainer.rgb_in_mask else "colour loss on every pixel (the masked-out pixels are one colour)")
        on_start(cfg, trainer.step_i, str(dev), info)
    health = HealthCheck(cfg, scene)
    if trainer.step_i > 0:
        health.seed(_log_records(run_dir))
    warnings: list[str] = []
    t0 = time.perf_counter()
    start_step = trainer.step_i
    times: list[float] = []
    last: dict[str, Any] = {}
    status = "done"
    progress = make_progress() if show_progress else None
    tb = TensorBoardLog(run_dir, trainer.step_i, tensorboard)
    if tb.note:
        console.print(f"[yellow]note:[/] {tb.note}", highlight=False)
    with _Interrupt() as intr, (progress if progress is not None else _Null()):
        task = progress.add_task("fit", total=tc.iters, completed=trainer.step_i, status="") if progress else None
        log = open(run_dir / runs.LOG, "a")
        try:
            while trainer.step_i < end:
                ts = time.perf_counter()
                rec = trainer.step()
                dt = time.perf_counter() - ts
                times.append(dt)
                rec["s_it"] = dt
                last = rec
                if rec.get("skipped"):
                    log.write(json.dumps({"step": rec["step"], "skipped": True, "reason": "non-finite loss or gradient"}) + "\n")
                    log.flush()
                    if trainer.nan_run >= tc.nan_patience:
                        raise TrainingError(
                            f"{run_dir}: {trainer.nan_run} consecutive steps gave NaN/inf (last at step {rec['step']}); "
                            f"stopped; the last good checkpoint {ckpt} is intact")
                s = trainer.step_i
                if s % tc.log_every == 0 or s == end:
                    window = times[-tc.log_every:]
                    rec["s_it"] = float(np.mean(window))
                    log.write(json.dumps(rec) + "\n")
                    tb.scalars(s, rec)
                    for w in health.update(s, rec, trainer):
                        warnings.append(w)
                        log.write(json.dumps({"step": s, "warning": w}) + "\n")
                        console.print(f"[yellow]warning:[/] {w}", highlight=False)
                    log.flush()
                if progress is not None:
                    progress.update(task, completed=s, status=f"stage {rec['stage']} loss {rec['loss']:.4f} psnr {rec.get('psnr', float('nan')):.2f}")
                if tc.preview_every > 0 and s % tc.preview_every == 0 and s < cfg.train.iters:
                    save_preview(trainer, run_dir, preview_frame, tb)
                if tc.eval_every > 0 and s % tc.eval_every == 0 and s < cfg.train.iters:
                    p_test = trainer.evaluate(tc.eval_views, tc.eval_width)  # keeps the RNG state: resume stays exact
                    if p_test is not None:
                        log.write(json.dumps({"step": s, "psnr_test": p_test, **(
                            {"psnr_test_mask": trainer.last_eval["psnr_mask"]} if "psnr_mask" in trainer.last_eval else {})}) + "\n")
                        tb.evaluation(s, p_test, trainer.last_eval.get("psnr_mask"))
                if s % tc.ckpt_every == 0 and s < end:
                    tb.flush()
                    save("running")
                if intr.hit:
                    status = "interrupted"
                    break
        finally:
            log.close()
            tb.flush()
    if status == "interrupted":
        tb.close()
        save("interrupted")
        console.print(f"[yellow]interrupted at step {trainer.step_i}; checkpoint saved to {ckpt}[/]")
        raise KeyboardInterrupt
    wall = time.perf_counter() - t0
    spi = float(np.mean(times)) if times else 0.0
    if trainer.step_i < cfg.train.iters:
        save("stopped")
        tb.close()
        return FitResult(run_dir, trainer.step_i, "stopped", wall, spi, None, last, warnings=warnings)
    save("evaluating")
    psnr = trainer.evaluate(tc.eval_views, tc.eval_width, progress=show_progress)
    if tc.preview_every > 0:
        save_preview(trainer, run_dir, preview_frame, tb)
    tb.evaluation(trainer.step_i, psnr, trainer.last_eval.get("psnr_mask"))
    tb.close()
    if not times and prev_info.get("s_per_it"):  # a finished run opened again: keep its own speed and time
        spi, wall = float(prev_info["s_per_it"]), float(prev_info.get("train_wall_s", wall))
        warnings = list(prev_info.get("warnings", [])) + warnings
    _write_info(run_dir, scene, cfg, trainer.step_i, "done", psnr_test=psnr, s_per_it=spi,
                train_wall_s=wall, steps_this_session=trainer.step_i - start_step, warnings=warnings,
                **({"psnr_test_mask": trainer.last_eval["psnr_mask"]} if "psnr_mask" in trainer.last_eval else {}))
    return FitResult(run_dir, trainer.step_i, "done", wall, spi, psnr, last, trainer.last_eval.get("psnr_mask"), warnings)


def _log_records(run_dir: Path) -> list[dict]:
    return [rec for _, rec in runs.read_log(run_dir)]


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
