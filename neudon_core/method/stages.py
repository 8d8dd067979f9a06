"""The two stages of one run (sec. 3.5) and the switch between them: one table, used by trainer and tests."""

from __future__ import annotations

from dataclasses import dataclass


def switch_step(cfg) -> int:
    """First step of stage 2 (iters when the run is single-stage)."""
    frac = cfg.train.stage_switch
    return cfg.train.iters if frac >= 1.0 else int(round(frac * cfg.train.iters))


def stage_at(cfg, step: int) -> int:
    return 1 if step < switch_step(cfg) else 2


@dataclass(frozen=True)
class StageSettings:
    """Everything the stage switch changes (METHOD.md 'Losses and stages'), and nothing else."""

    density: str  # the density of the rendering (render.density_stage1 / _stage2)
    grad_mode: str  # numerical | analytic SDF gradients
    nll: float  # weight of the Monte Carlo colour NLL (0: no Monte Carlo draws)
    bias: bool  # the bias-correction term (its weight follows its own ramp)
    smooth: float  # weight of the smoothness term (eq. 11)
    lipschitz: float  # weight of the colour network's Lipschitz bound
    adaptive: bool  # uncertainty-adaptive weights on eikonal and smoothness
    uncertainty_frozen: bool  # phi_u (and the features it reads) no longer train


def stage_settings(cfg, stage: int) -> StageSettings:
    unc = cfg.model.uncertainty
    if stage == 1:
        return StageSettings(
            density=cfg.render.density_stage1,
            grad_mode=cfg.train.grad_stage1,
            nll=cfg.loss.nll if unc else 0.0,
            bias=True,
            smooth=cfg.loss.smooth_stage1,
            lipschitz=0.0,
            adaptive=bool(cfg.loss.adaptive and cfg.loss.adaptive_stage1 and unc),
            uncertainty_frozen=False,
        )
    return StageSettings(
        density=cfg.render.density_stage2,
        grad_mode=cfg.train.grad_stage2,
        nll=0.0,
        bias=False,
        smooth=cfg.loss.smooth,
        lipschitz=cfg.loss.lipschitz,
        adaptive=bool(cfg.loss.adaptive and unc),
        uncertainty_frozen=True,
    )
