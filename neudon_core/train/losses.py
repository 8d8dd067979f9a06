"""Every loss of METHOD.md, one function each (equation numbers from the paper)."""

from __future__ import annotations

import torch


def rgb_l1(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    return (pred - gt).abs().mean()


def beta_nll(pred: torch.Tensor, gt: torch.Tensor, var_c: torch.Tensor, gamma: float = 0.5,
             eps: float = 1e-3) -> torch.Tensor:
    """Eq. 8 (beta-NLL): sg(beta_C^gamma) * (|C - C_gt|_1 / (beta_C + eps) + log(beta_C + eps))."""
    beta = torch.sqrt(var_c.clamp_min(0) + 1e-12)
    err = (pred - gt).abs().mean(-1)
    nll = err / (beta + eps) + torch.log(beta + eps)
    return (beta.detach() ** gamma * nll).mean()


def ambiguity(ray_log_var: torch.Tensor, pred: torch.Tensor, gt: torch.Tensor, sensitivity: torch.Tensor,
              floor: float, cap: float) -> torch.Tensor:
    """Our extension (preset `ambiguity`): pull log beta_f^2 at the ray's surface to log of the variance the
    colour cannot rule out, (max(|C - C_gt|, floor) / |dC/df|)^2, capped (see render.colour_sensitivity)."""
    with torch.no_grad():
        res = (pred - gt).abs().mean(-1).clamp_min(floor)
        target = (res / sensitivity.clamp_min(1e-6)) ** 2
        if cap > 0:
            target = target.clamp(max=cap)
        target = torch.log(target.clamp_min(1e-12))
    return ((ray_log_var - target) ** 2).mean()


def adaptive_weights(var: torch.Tensor, mu: float, eta: float, k: float, tau: float,
                     ref: torch.Tensor | None = None) -> torch.Tensor:
    """Supp. eq. 3: w = mu + eta / (1 + exp(-k (beta~ - tau))), beta~ = min-max of beta_f^2 (detached)."""
    v = var.detach()
    r = v if ref is None else ref.detach()
    lo, hi = r.min(), r.max()
    bt = ((v - lo) / (hi - lo + 1e-8)).clamp(0.0, 1.0)
    return mu + eta * torch.sigmoid(k * (bt - tau))


def eikonal(grad: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    e = (grad.norm(dim=-1) - 1.0) ** 2
    return e.mean() if weights is None else (weights * e).mean()


def bias_correction(f_after: torch.Tensor) -> torch.Tensor:
    """Supp. eq. 5: mean over rays of max(f(r(t* + eps)), 0)."""
    return torch.relu(f_after).mean()


def smoothness(n0: torch.Tensor, n1: torch.Tensor, weights: torch.Tensor | None = None,
               form: str = "paper") -> torch.Tensor:
    """Eq. 11: (n(x) . n(x + eps_t) - 1)^2 for unit normals; `form="l2"` (ours): |n(x) - n(x + eps_t)|^2 =
    2 (1 - n . n'), of second order in the angle between the normals where eq. 11 is of fourth."""
    dot = (n0 * n1).sum(-1)
    e = 2.0 * (1.0 - dot) if form == "l2" else (dot - 1.0) ** 2
    return e.mean() if weights is None else (weights * e).mean()


def mask_bce(acc: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """NeuS-style: rendered opacity vs mask. Biased at finite scale: the density's halo makes a silhouette
    look ~0.25 s wider than the zero level (more at high curvature), so the fit shrinks convex parts."""
    if not bool(torch.isfinite(acc).all()):  # NaNs go on to the step's NaN guard, not to BCE's range check
        return acc.sum() * float("nan")
    a = acc.clamp(1e-4, 1 - 1e-4)
    return torch.nn.functional.binary_cross_entropy(a, mask.to(a.dtype))


def free_space(acc: torch.Tensor) -> torch.Tensor:
    """-log(1 - opacity) of rays known to end on the backdrop: BCE against an empty mask, one-sided."""
    if not bool(torch.isfinite(acc).all()):
        return acc.sum() * float("nan")
    return -torch.log1p(-acc.clamp(0.0, 1 - 1e-4)).mean()


def mask_sdf_bce(f: torch.Tensor, mask: torch.Tensor, eps: float) -> torch.Tensor:
    """IDR-style: a ray hits iff its smallest SDF sample is negative, a logistic of -min f / eps vs the mask.

    Supervises the zero level itself, so silhouettes are not biased by the density's halo; `eps` follows
    the density scale so the penalty sharpens with the surface. f: (rays, samples)."""
    logit = -f.min(dim=1).values / eps
    return torch.nn.functional.binary_cross_entropy_with_logits(logit, mask.to(logit.dtype))


def curvature(laplacian: torch.Tensor) -> torch.Tensor:
    """Neuralangelo: mean |Laplacian of f|."""
    return laplacian.abs().mean()


def psnr(pred: torch.Tensor, gt: torch.Tensor) -> float:
    mse = float(((pred - gt) ** 2).mean())
    return float("inf") if mse <= 0 else -10.0 * torch.log10(torch.tensor(mse)).item()


def scale_shift(pred: torch.Tensor, gt: torch.Tensor, group: torch.Tensor | None = None,
                n_groups: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Per group (image), the least-squares (a, b) with a * pred + b ~ gt (MonoSDF's closed form; a
    monocular depth map is known up to an affine map per image). Groups too small to fit keep (1, 0)."""
    g = torch.zeros_like(pred, dtype=torch.long) if group is None else group
    k = n_groups if group is not None else 1

    def s(v: torch.Tensor) -> torch.Tensor:
        return torch.zeros(k, dtype=pred.dtype, device=pred.device).index_add(0, g, v)

    n, sp, sg = s(torch.ones_like(pred)), s(pred), s(gt)
    spp, spg = s(pred * pred), s(pred * gt)
    det = spp * n - sp * sp
    ok = (n >= 3) & (det.abs() > 1e-12 * (spp * n).clamp_min(1e-30))
    safe = torch.where(ok, det, torch.ones_like(det))
    a = torch.where(ok, (n * spg - sp * sg) / safe, torch.ones_like(det))
    b = torch.where(ok, (spp * sg - sp * spg) / safe, torch.zeros_like(det))
    return a[g], b[g]


def depth_prior(pred: torch.Tensor, gt: torch.Tensor, group: torch.Tensor | None = None, n_groups: int = 1,
                align: str = "image", target_scale: float = 1.0) -> torch.Tensor:
    """MonoSDF's scale-and-shift-invariant depth loss: mean (a pred + b - gt')^2 / 2 over rays with a depth,
    (a, b) solved per image in closed form (gradient flows through them, as in MonoSDF), gt' = gt *
    target_scale + 0.5 (MonoSDF's code scales its targets by 50 before the fit, which sets the term's
    strength: the loss grows with the square of the target's scale). align="none" compares metric depth
    (a sensor's, in the scene's normalised units), both sides times target_scale."""
    if align == "none":
        return 0.5 * (((pred - gt) * target_scale) ** 2).mean()
    gt = gt * target_scale + 0.5
    a, b = scale_shift(pred, gt, group, n_groups)
    return 0.5 * ((a * pred + b - gt) ** 2).mean()


def normal_prior(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """MonoSDF's normal loss: L1 plus angular (1 - cos) between the rendered and the prior unit normals."""
    p = torch.nn.functional.normalize(pred, dim=-1)
    q = torch.nn.functional.normalize(gt, dim=-1)
    return (p - q).abs().sum(-1).mean() + (1.0 - (p * q).sum(-1)).mean()
