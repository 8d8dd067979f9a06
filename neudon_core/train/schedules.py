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


def s_sched(cfg, step: int) -> float:
    """Global scale cap: exponential anneal s_start -> s_end over the first s_anneal_frac of the run."""
    s = cfg.schedule
    t = min(1.0, _progress(cfg, step) / max(s.s_anneal_frac, 1e-9))
    return s.s_start * (s.s_end / s.s_start) ** t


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
    from neudon_core.fields.encoding import HashGridConfig

    g = cfg.grid
    return HashGridConfig(n_levels=g.n_levels, base_res=g.base_res, finest_res=g.finest_res).growth()


def curvature_weight(cfg, step: int) -> float:
    """Neuralangelo's curvature weight: ramped up over the lr warm-up, then divided by growth^(active - 1).

    Why the decay: the Laplacian of a finer field is larger, so a fixed weight ends up smoothing away the
    detail the new levels add (measured on the built-in room: with the fixed 5e-4 the learned NeuS scale
    stayed at 0.06 instead of falling below 0.01, F1@0.01 0.05). Neuralangelo applies the undecayed weight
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
