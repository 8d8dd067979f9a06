"""The full render of a ray batch: proposal sampling, SDF field, density, compositing, MC uncertainty.

Everything a loss needs is returned in one dict, so losses never re-run a field.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .density import alpha_for, alpha_from_density
from .sampling import interlevel_loss, sample_pdf, uniform_edges
from ..fields.fieldset import bound_variance
from .volume import mc_sdf_draws, mc_color_variance, weights_from_alpha


@dataclass
class RenderState:
    """What changes with the step and the stage (see train.stages)."""

    stage: int = 1
    density: str = "volsdf"
    grad_mode: str = "numerical"
    s_sched: float = 0.1
    mc: bool = False  # Monte Carlo colour variance (NLL)
    training: bool = True
    num_step_max: float = 0.1
    num_step_min: float = 1.0 / 8192
    num_step_fixed: float = 0.0  # >0: the same step everywhere (Neuralangelo)
    laplacian: bool = False
    fprime_min: float = 0.1
    n_mc: int = 10
    s_learned: bool = False
    num_taps: int = 6  # numerical gradient stencil: 6 (central, paper) or 4 (tetrahedron)
    var_cap: float = 0.0  # bound on beta_f^2 this step (fields.fieldset.variance_cap); 0 = none


def _point_grads(geo, x: torch.Tensor, st: RenderState):
    """f, z, feats, grad (+ laplacian) at x by the stage's gradient mode."""
    lap = None
    if st.grad_mode == "analytic":
        f, z, feats, grad = geo.forward_with_grad(x)
    else:
        f, z, feats = geo(x)
        if st.num_step_fixed > 0:
            step = torch.full_like(f, st.num_step_fixed)
        elif st.training:
            step = (torch.rand_like(f) * st.num_step_max).clamp_min(st.num_step_min)
        else:
            step = torch.full_like(f, st.num_step_min)
        grad, fsum = geo.numerical_grad(x, step, with_laplacian=st.laplacian, taps=6 if st.laplacian else st.num_taps)
        if st.laplacian:
            lap = (fsum - 6 * f) / step**2
    return f, z, feats, grad, lap


def render_rays(fields, o: torch.Tensor, d: torch.Tensor, near: torch.Tensor, far: torch.Tensor,
                image_ids: torch.Tensor | None, st: RenderState, cfg, bg_color: torch.Tensor | None = None) -> dict:
    R = o.shape[0]
    pc = cfg.proposal
    out: dict = {}
    # ---- proposal sampling ------------------------------------------------------------------
    if len(fields.proposals) > 0:
        edges = uniform_edges(near, far, pc.samples[0], st.training)
        prop_hist = []
        for lvl, prop in enumerate(fields.proposals):
            mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
            x = o[:, None] + d[:, None] * mids[..., None]
            sig = prop(x.reshape(-1, 3)).reshape(R, -1)
            w, _ = weights_from_alpha(alpha_from_density(sig, edges[:, 1:] - edges[:, :-1]))
            prop_hist.append((edges, w))
            n_next = pc.samples[lvl + 1] if lvl + 1 < len(pc.samples) else pc.n_final
            edges = sample_pdf(edges, w, n_next, st.training)
    else:
        edges = uniform_edges(near, far, pc.n_final, st.training)
        prop_hist = []
    mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
    delta = edges[:, 1:] - edges[:, :-1]
    S = mids.shape[1]
    x = (o[:, None] + d[:, None] * mids[..., None]).reshape(-1, 3)
    dirs = d[:, None].expand(R, S, 3).reshape(-1, 3)

    # ---- fields ---------------------------------------------------------------------------------
    geo = fields.geometry
    f, z, feats, grad, lap = _point_grads(geo, x, st)
    normal = F.normalize(grad, dim=-1)
    var_raw = fields.raw_variance(x, feats)
    var = None if var_raw is None else bound_variance(var_raw, st.var_cap)
    s_u = fields.scale(z, dirs, var)
    s = s_u if st.s_learned else torch.minimum(s_u, torch.full_like(s_u, st.s_sched))
    ids = None if image_ids is None else image_ids[:, None].expand(R, S).reshape(-1)
    rgb = fields.color(x, z, normal, dirs, ids)

    fR, sR = f.reshape(R, S), s.reshape(R, S)
    fprime = (grad * dirs).sum(-1).reshape(R, S)
    alpha = alpha_for(st.density, fR, fprime, delta, sR, st.fprime_min)
    w, t_last = weights_from_alpha(alpha)
    rgbR = rgb.reshape(R, S, 3)
    color = (w[..., None] * rgbR).sum(1)

    # ---- background -----------------------------------------------------------------------------
    bg = None
    if fields.background is not None and hasattr(fields.background, "color"):
        bg = fields.background.color().expand(R, 3)
    elif fields.background is not None:
        disp = torch.linspace(1.0, 1e-3, cfg.render.n_bg + 1, device=o.device, dtype=o.dtype)
        if st.training:
            disp = disp + (torch.rand(R, cfg.render.n_bg + 1, device=o.device) - 0.5) * (1.0 / cfg.render.n_bg) * 0.5
            disp = disp.clamp(1e-3, 1.0)
        else:
            disp = disp[None].expand(R, -1)
        tb = far[:, None] / disp
        bm = 0.5 * (tb[:, 1:] + tb[:, :-1])
        xb = (o[:, None] + d[:, None] * bm[..., None]).reshape(-1, 3)
        nb = bm.shape[1]
        sb, cb = fields.background(xb, d[:, None].expand(R, nb, 3).reshape(-1, 3))
        wb, _ = weights_from_alpha(alpha_from_density(sb.reshape(R, nb), tb[:, 1:] - tb[:, :-1]))
        bg = (wb[..., None] * cb.reshape(R, nb, 3)).sum(1)
    elif bg_color is not None:
        bg = bg_color.expand(R, 3)
    if bg is not None:
        color = color + t_last[:, None] * bg

    acc = w.sum(1)
    out.update(rgb=color, acc=acc, weights=w, depth=(w * mids).sum(1) / acc.clamp_min(1e-6),
               normal=(w[..., None] * normal.reshape(R, S, 3)).sum(1), f=f, grad=grad, x=x, var=var,
               scale=s, laplacian=lap, mids=mids, edges=edges)
    out["scale_map"] = (w * sR).sum(1)
    if var is not None:
        out["var_map"] = (w * var.reshape(R, S)).sum(1)
        out["var_raw_mean"] = var_raw.detach().mean()
    # ---- Monte Carlo uncertainty (sec. 3.2) ------------------------------------------------------
    if st.mc and var is not None:
        fn = mc_sdf_draws(fR, var.reshape(R, S), st.n_mc)
        alpha_n = alpha_for(st.density, fn, fprime[..., None], delta[..., None], sR[..., None], st.fprime_min)
        out["rgb_var"] = mc_color_variance(alpha_n, rgbR, bg)
    # ---- proposal supervision -----------------------------------------------------------------
    if prop_hist and st.training:
        out["interlevel"] = sum(interlevel_loss(edges, w, e, wp) for e, wp in prop_hist)
    # surface point per ray (argmax of the weights), used by the bias and smoothness losses
    imax = w.argmax(1)
    out["t_star"] = mids.gather(1, imax[:, None])[:, 0]
    return out
