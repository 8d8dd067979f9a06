"""The full render of a ray batch: proposal sampling, SDF field, density, compositing, MC uncertainty.

Everything a loss needs is returned in one dict, so losses never re-run a field.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .density import alpha_for, alpha_from_density
from .sampling import distortion_loss, interlevel_loss, sample_pdf, uniform_edges
from ..fields.fieldset import bound_variance
from .volume import draw_colors_variance, mc_sdf_draws, weights_from_alpha
from ..fields.geometry import TETRA_STENCIL, stencil_grad


@dataclass
class RenderState:
    """What changes with the step and the stage (see method.stages)."""

    stage: int = 1
    density: str = "volsdf"
    grad_mode: str = "numerical"
    s_bound: float = float("inf")  # upper bound of the scale this step (method.schedules.s_bound)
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



@dataclass
class RenderOutput:
    """What `render_rays` gives the losses, previews and logs; per ray (R, ...) or per sample (R * S, ...).

    Optional fields are None where the stage or the preset does not compute them."""

    rgb: torch.Tensor  # (R, 3) composited colour, background included
    acc: torch.Tensor  # (R,) opacity of the SDF part
    weights: torch.Tensor  # (R, S)
    depth: torch.Tensor  # (R,) weights' mean distance along the ray
    normal: torch.Tensor  # (R, 3) weights' mean normal
    f: torch.Tensor  # (R * S,) SDF at the samples
    grad: torch.Tensor  # (R * S, 3) SDF gradient at the samples
    x: torch.Tensor  # (R * S, 3) sample points
    scale: torch.Tensor  # (R * S,) density scale used
    mids: torch.Tensor  # (R, S) sample distances
    edges: torch.Tensor  # (R, S + 1) sample interval edges
    scale_map: torch.Tensor  # (R,) weights' mean scale
    t_star: torch.Tensor  # (R,) sample of the largest weight (bias and smoothness losses)
    var: torch.Tensor | None = None  # (R * S,) bounded beta_f^2
    laplacian: torch.Tensor | None = None  # (R * S,) with the curvature loss
    s_free: torch.Tensor | None = None  # share of samples with s_u below the bound
    var_map: torch.Tensor | None = None  # (R,) weights' mean beta_f^2
    var_raw_mean: torch.Tensor | None = None  # mean phi_u output before the bound
    mc_share: float | None = None  # share of samples given per-draw Monte Carlo colours
    rgb_var: torch.Tensor | None = None  # (R, 3) Monte Carlo colour variance beta_C^2
    colour_sensitivity: torch.Tensor | None = None  # (R,) preset `ambiguity`
    ray_log_var: torch.Tensor | None = None  # (R,) preset `ambiguity`
    interlevel: torch.Tensor | None = None  # proposal supervision loss (training)
    bg_distortion: torch.Tensor | None = None  # the NeRF++ background's distortion loss (loss.bg_distortion)
    t_median: torch.Tensor | None = None  # (R,) with loss.bias_t = median

def _point_grads(geo, x: torch.Tensor, st: RenderState, want_taps: bool = False):
    """f, z, feats, grad (+ laplacian) at x by the stage's gradient mode; with `want_taps` (numerical mode)
    also (tap points, tap features, step) of the stencil, else None."""
    lap = taps = None
    if st.grad_mode == "analytic":
        f, z, feats, grad = geo.forward_with_grad(x)
    else:
        shape = x.shape[:1]
        if st.num_step_fixed > 0:
            step = torch.full(shape, st.num_step_fixed, device=x.device, dtype=x.dtype)
        elif st.training:
            step = (torch.rand(shape, device=x.device, dtype=x.dtype) * st.num_step_max).clamp_min(st.num_step_min)
        else:
            step = torch.full(shape, st.num_step_min, device=x.device, dtype=x.dtype)
        f, z, feats, grad, fsum, extra = geo.forward_numerical(x, step, with_laplacian=st.laplacian,
                                                               taps=6 if st.laplacian else st.num_taps,
                                                               tap_feats=want_taps)
        if st.laplacian:
            lap = (fsum - 6 * f) / step**2
        if extra is not None:
            taps = (*extra, step)
    return f, z, feats, grad, lap, taps


def _beta_grad(fields, x: torch.Tensor, st: RenderState, taps, idx: torch.Tensor) -> torch.Tensor:
    """grad beta_f (K, 3) at the samples x[idx], on the numerical-gradient stencil (reusing its grid
    features), so the n-th draw's normal is normalise(grad f + eps_n grad beta_f) (METHOD.md, Uncertainty
    by Monte Carlo)."""
    if taps is None:  # analytic stage: a tetrahedron of its own (phi_u detaches its features anyway)
        xi = x[idx]
        step = torch.full_like(xi[:, 0], max(0.5 * st.num_step_max, st.num_step_min))
        xt = xi[:, None, :] + torch.tensor(TETRA_STENCIL, device=x.device, dtype=x.dtype)[None] * step[:, None, None]
        with torch.no_grad():
            ft = fields.geometry.grid(xt.reshape(-1, 3)).reshape(xt.shape[0], 4, -1)
    else:
        xt, ft, step = (t[idx] for t in taps)
    n, t = xt.shape[:2]
    vt = bound_variance(fields.raw_variance(xt.reshape(-1, 3), ft.reshape(n * t, -1)), st.var_cap)
    return stencil_grad(torch.sqrt(vt).reshape(n, t), step)


def _draw_colors(fields, x, z, normal, grad, st, taps, dirs, ids, eps, w_n, rgb, R: int, S: int,
                 frozen: bool = False):
    """Per-draw colours c_n = phi_c(z, d, n_n) (R, S, N, 3) where any draw's weight is > MC_WEIGHT_MIN;
    elsewhere every draw keeps the mean colour (its weight bounds what that changes). -> (colours, share of
    the samples that got per-draw colours)."""
    N = eps.shape[-1]
    keep = (w_n.detach().amax(1) > MC_WEIGHT_MIN).reshape(-1)  # (R*S,) from (R, N, S)
    full = rgb.reshape(R * S, 1, 3).expand(R * S, N, 3)
    idx = keep.nonzero()[:, 0]
    if idx.numel() == 0:
        return full.reshape(R, S, N, 3), 0.0
    e = eps.reshape(R * S, N)[idx]
    grad_beta = _beta_grad(fields, x, st, taps, idx)
    n_n = F.normalize(grad[idx, None, :] + e[..., None] * grad_beta[:, None, :], dim=-1)
    c = fields.color.forward_draws(x[idx], z[idx], normal[idx], n_n, dirs[idx], None if ids is None else ids[idx],
                                   frozen)
    return full.index_put((idx,), c).reshape(R, S, N, 3), idx.numel() / (R * S)


MC_WEIGHT_MIN = 1e-3  # per-draw colours only for samples some draw weights above this (examples/design-notes.md)


def proposal_edges(fields, o: torch.Tensor, d: torch.Tensor, near: torch.Tensor, far: torch.Tensor, training: bool,
                   pc) -> tuple[torch.Tensor, list]:
    """The final samples' interval edges (R, n_final + 1) from the proposal fields (Mip-NeRF 360), and each
    level's (edges, weights) for the interlevel loss; uniform edges where there are no proposals."""
    if len(fields.proposals) == 0:
        return uniform_edges(near, far, pc.n_final, training), []
    R = o.shape[0]
    edges = uniform_edges(near, far, pc.samples[0], training)
    prop_hist = []
    for lvl, prop in enumerate(fields.proposals):
        mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
        x = o[:, None] + d[:, None] * mids[..., None]
        sig = prop(x.reshape(-1, 3)).reshape(R, -1)
        w, _ = weights_from_alpha(alpha_from_density(sig, edges[:, 1:] - edges[:, :-1]))
        prop_hist.append((edges, w))
        n_next = pc.samples[lvl + 1] if lvl + 1 < len(pc.samples) else pc.n_final
        edges = sample_pdf(edges, w, n_next, training)
    return edges, prop_hist


def background_colour(fields, o: torch.Tensor, d: torch.Tensor, far: torch.Tensor, training: bool,
                      cfg) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The colour behind the region of interest (R, 3) from the scene's background model (a learned constant, or
    NeRF++ sampled linearly in disparity past `far`), and NeRF++'s distortion loss; (None, None) without one."""
    if fields.background is None:
        return None, None
    R = o.shape[0]
    if hasattr(fields.background, "color"):
        return fields.background.color().expand(R, 3), None
    disp = torch.linspace(1.0, 1e-3, cfg.render.n_bg + 1, device=o.device, dtype=o.dtype)
    if training:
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
    bg_distortion = None
    if training and cfg.loss.bg_distortion > 0:  # over 1 - disparity in [0, 1): near and far count alike
        bg_distortion = distortion_loss(1.0 - disp, wb)
    return bg, bg_distortion


def render_rays(fields, o: torch.Tensor, d: torch.Tensor, near: torch.Tensor, far: torch.Tensor,
                image_ids: torch.Tensor | None, st: RenderState, cfg, bg_color: torch.Tensor | None = None) -> RenderOutput:
    R = o.shape[0]
    pc = cfg.proposal
    edges, prop_hist = proposal_edges(fields, o, d, near, far, st.training, pc)
    mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
    delta = edges[:, 1:] - edges[:, :-1]
    S = mids.shape[1]
    x = (o[:, None] + d[:, None] * mids[..., None]).reshape(-1, 3)
    dirs = d[:, None].expand(R, S, 3).reshape(-1, 3)

    # ---- fields ---------------------------------------------------------------------------------
    geo = fields.geometry
    per_draw = st.mc and cfg.render.mc_colors == "per_draw" and fields.uncertainty is not None
    f, z, feats, grad, lap, taps = _point_grads(geo, x, st, want_taps=per_draw)
    normal = F.normalize(grad, dim=-1)
    var_raw = fields.raw_variance(x, feats)
    var = None if var_raw is None else bound_variance(var_raw, st.var_cap)
    s_u = fields.scale(z, dirs, var)
    s = s_u if st.s_learned else s_u.clamp(max=st.s_bound)
    ids = None if image_ids is None else image_ids[:, None].expand(R, S).reshape(-1)
    rgb = fields.color(x, z, normal, dirs, ids)

    fR, sR = f.reshape(R, S), s.reshape(R, S)
    fprime = (grad * dirs).sum(-1).reshape(R, S)
    alpha = alpha_for(st.density, fR, fprime, delta, sR, st.fprime_min)
    w, t_last = weights_from_alpha(alpha)
    rgbR = rgb.reshape(R, S, 3)
    color = (w[..., None] * rgbR).sum(1)

    # ---- background -----------------------------------------------------------------------------
    bg, bg_distortion = background_colour(fields, o, d, far, st.training, cfg)
    if bg is None and bg_color is not None:
        bg = bg_color.expand(R, 3)
    elif bg is None and cfg.render.indoor_far == "last" and fields.scene_kind == "indoor":
        # a closed room: what a ray has left at the region's face is the wall it is in, not black; with black
        # a wall just inside the face renders darker than its photos and walks toward the cameras for opacity
        bg = rgbR[:, -1]
    if bg is not None:
        color = color + t_last[:, None] * bg

    acc = w.sum(1)
    out = RenderOutput(rgb=color, acc=acc, weights=w, depth=(w * mids).sum(1) / acc.clamp_min(1e-6),
                       normal=(w[..., None] * normal.reshape(R, S, 3)).sum(1), f=f, grad=grad, x=x, var=var,
                       scale=s, laplacian=lap, mids=mids, edges=edges, scale_map=(w * sR).sum(1),
                       t_star=mids.gather(1, w.argmax(1)[:, None])[:, 0], bg_distortion=bg_distortion)
    if not st.s_learned:
        out.s_free = (s_u.detach() < st.s_bound).float().mean()
    if var is not None:
        out.var_map = (w * var.reshape(R, S)).sum(1)
        out.var_raw_mean = var_raw.detach().mean()
    # ---- Monte Carlo uncertainty (sec. 3.2) ------------------------------------------------------
    if st.mc and var is not None:
        # loss.nll_to=variance (ours): the draws see the mean field as constants, so the NLL trains phi_u only
        frozen = cfg.loss.nll_to == "variance"
        keep = (lambda t: t.detach()) if frozen else (lambda t: t)
        eps = torch.randn(R, S, st.n_mc, device=o.device, dtype=fR.dtype)
        fn = mc_sdf_draws(keep(fR), var.reshape(R, S), st.n_mc, eps)
        alpha_n = alpha_for(st.density, fn, keep(fprime)[..., None], delta[..., None], keep(sR)[..., None],
                            st.fprime_min)
        w_n, t_n = weights_from_alpha(alpha_n.transpose(1, 2))  # (R, N, S), (R, N)
        rgb_n = keep(rgbR)
        if per_draw:
            rgb_n, out.mc_share = _draw_colors(fields, x, keep(z), normal, keep(grad), st, taps, dirs, ids, eps,
                                               w_n, keep(rgb), R, S, frozen)
        out.rgb_var = draw_colors_variance(w_n, t_n, rgb_n, None if bg is None else keep(bg))
        if cfg.loss.ambiguity > 0:
            out.colour_sensitivity, out.ray_log_var = colour_sensitivity(fR, fprime, delta, sR, rgbR, bg, st,
                                                                         w.detach(), var.reshape(R, S))
    # ---- proposal supervision -----------------------------------------------------------------
    if prop_hist and st.training:
        out.interlevel = sum(interlevel_loss(edges, w, e, wp) for e, wp in prop_hist)
    if cfg.loss.bias_t == "median":  # only the bias loss reads it
        out.t_median = median_depth(w.detach(), edges)
    return out


def colour_sensitivity(f, fprime, delta, s, rgb, bg, st: RenderState, w, var) -> tuple[torch.Tensor, torch.Tensor]:
    """How much the ray's colour changes when its surface moves: |C(f + s) - C(f - s)| / 2 s̄ (our extension,
    preset `ambiguity`; not in the paper).

    Why: the Monte Carlo NLL gives phi_u a gradient only where beta_C responds to beta_f, i.e. where the
    colour changes with the geometry; on a textureless wall it does not, so beta_f there stays wherever it
    started. The delta method says an SDF error beta_f shows as a colour error |dC/df| beta_f, so the
    variance the colour cannot rule out is (residual / |dC/df|)^2: large exactly where the photos are
    ambiguous. Returns the sensitivity (R,) (no gradient) and the weight-averaged log beta_f^2 (R,)
    (gradient to phi_u only)."""
    with torch.no_grad():
        cs = []
        for sign in (1.0, -1.0):
            a = alpha_for(st.density, f + sign * s, fprime, delta, s, st.fprime_min)
            wk, tk = weights_from_alpha(a)
            c = (wk[..., None] * rgb.detach()).sum(1)
            if bg is not None:
                c = c + tk[:, None] * bg.detach()
            cs.append(c)
        s_ray = (w * s).sum(1) / w.sum(1).clamp_min(1e-6)
        sens = (cs[0] - cs[1]).abs().mean(-1) / (2 * s_ray.clamp_min(1e-6))
    logv = (w * torch.log(var)).sum(1) / w.sum(1).clamp_min(1e-6)
    return sens, logv


def median_depth(w: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """Where the accumulated weight reaches half the ray's opacity, linear within the sample's interval.

    Unlike the argmax of the weights at sample midpoints, it is not quantised to the sample spacing
    (with 32 final samples the argmax sits up to half a spacing in front of the peak)."""
    cw = torch.cumsum(w, 1)
    half = 0.5 * cw[:, -1:]
    i = torch.searchsorted(cw.contiguous(), half.contiguous()).clamp(max=w.shape[1] - 1)
    before = torch.where(i > 0, cw.gather(1, (i - 1).clamp_min(0)), torch.zeros_like(half))
    frac = ((half - before) / w.gather(1, i).clamp_min(1e-12)).clamp(0.0, 1.0)
    lo, hi = edges.gather(1, i), edges.gather(1, i + 1)
    return (lo + frac * (hi - lo))[:, 0]
