"""Step-dependent values, all as fractions of the run so shorter profiles scale (supp. A.2)."""

from __future__ import annotations

import math


def _progress(cfg, step: int) -> float:
    return min(max(step / max(cfg.train.iters, 1), 0.0), 1.0)


def fg_lr(cfg, step: int) -> float:
    """Networks and grid: warm-up, then steps x0.1 at 53% / 80% (paper) or exponential decay (cpu)."""
    s, p = cfg.schedule, _progress(cfg, step)
    warm = min(1.0, (p / s.warmup_frac)) if s.warmup_frac > 0 else 1.0
    if s.decay == "exp":
        return s.lr * warm * s.exp_final**p
    n = sum(p >= a for a in s.decay_at)
    return s.lr * warm * s.decay_factor**n


def bg_lr(cfg, step: int) -> float:
    a, b = cfg.schedule.bg_lr
    return a * (b / a) ** _progress(cfg, step)


def proposal_lr(cfg, step: int) -> float:
    s, p = cfg.schedule, _progress(cfg, step)
    return cfg.proposal.lr * s.prop_decay_factor ** sum(p >= a for a in s.prop_decay_at)


def s_bound(cfg, step: int) -> float:
    """Upper bound of the scale, s = min(s_u, bound) (supp., "scale parameter visualisation").

    In each stage it falls exponentially from infinity to that stage's end value (stage 1: 0.01, stage 2:
    3e-4 at the paper profile): bound = end * exp(k (1/p - 1)), p in (0, 1] the progress through the stage,
    k = ln(schedule.s_bound_mid) (10: the bound is 10x its end at the stage's middle). Why from infinity: a
    bound that starts at s_u's own initial value caps every sample from the first step, so phi_s gets no
    gradient and the uncertainty-aware scale is a no-op. Presets with one learned global scale (VolSDF, NeuS,
    Neuralangelo) have no bound.
    """
    if cfg.schedule.s_learned:
        return math.inf
    from .stages import switch_step

    sw, n = switch_step(cfg), max(cfg.train.iters, 1)
    ends = cfg.schedule.s_bound_ends
    start, length, end = (0, sw, ends[0]) if step < sw else (sw, n - sw, ends[-1])
    p = min(max(step - start + 1, 1) / max(length, 1), 1.0)
    e = math.log(cfg.schedule.s_bound_mid) * (1.0 / p - 1.0)
    return math.inf if e > 60.0 else end * math.exp(e)


def scale_ref(cfg, step: int) -> float:
    """A finite stand-in for the scale at `step`: the bound, never above s_u's initial value.

    For what needs a length on the density's scale (the variance bound, the IDR mask loss' sharpness)
    while the bound itself is still infinite.
    """
    return min(s_bound(cfg, step), cfg.schedule.s_start)


def var_cap(cfg, step: int) -> float:
    """The bound on beta_f^2 at `step` (fields.fieldset.variance_cap): it follows the scale through stage 1
    and keeps its stage-1 end value in stage 2, where phi_u is frozen (its output must not move either)."""
    from ..fields.fieldset import variance_cap
    from .stages import switch_step

    return variance_cap(cfg.model.var_bound, scale_ref(cfg, min(step, switch_step(cfg) - 1)))


def bias_weight(cfg, step: int, kind: str) -> float:
    """Outdoor 0.2; indoor (and objects) ramp 0.001 -> 0.1 over the first 10k of 300k iterations."""
    if kind not in cfg.loss.bias_kinds:
        return 0.0
    w = cfg.loss.bias
    if w >= 0:
        return w
    if kind == "outdoor":
        return 0.2
    a, b = cfg.loss.bias_ramp
    t = min(1.0, _progress(cfg, step) / max(cfg.loss.bias_ramp_frac, 1e-9))
    return a + (b - a) * t


def grid_growth(cfg) -> float:
    """Resolution ratio between consecutive levels of the geometry grid (the grid's own formula)."""
    return cfg.grid.growth()


def curvature_weight(cfg, step: int) -> float:
    """Neuralangelo's curvature weight: ramped up over the lr warm-up, then divided by growth^(active - 1).

    Why the decay: the Laplacian of a finer field is larger, so a fixed weight ends up smoothing away the
    detail the new levels add (examples/design-notes.md). Neuralangelo applies the undecayed weight
    during the warm-up and the decayed one after it; here the decay applies throughout, so the weight
    never jumps.
    """
    w = cfg.loss.curvature
    if w <= 0:
        return 0.0
    s, p = cfg.schedule, _progress(cfg, step)
    warm = min(1.0, p / s.warmup_frac) if s.warmup_frac > 0 else 1.0
    if s.coarse_to_fine:
        w = w / grid_growth(cfg) ** (active_levels(cfg, step) - 1)
    return w * warm


def active_levels(cfg, step: int) -> int:
    """Neuralangelo coarse-to-fine level activation."""
    s, L = cfg.schedule, cfg.grid.n_levels
    if not s.coarse_to_fine:
        return L
    t = min(1.0, _progress(cfg, step) / max(s.c2f_frac, 1e-9))
    return int(min(L, s.c2f_levels_start + math.floor((L - s.c2f_levels_start) * t)))
