"""A training-health check that speaks up once per problem, with the likely cause.

A user's first capture fails quietly otherwise: the loss goes down a little, the preview is a blob, and
the run takes its full time. Each check reads the log record of a step (and, rarely, the SDF at the
camera centres) and names the cause the symptom usually has in this method.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass
class HealthConfig:
    min_step: int = 200  # no verdicts before this step (warm-up, first sharpening)
    psnr_frac: float = 0.15  # PSNR-rise check from this share of the run on
    psnr_rise_db: float = 1.5  # least rise over the first logged window
    psnr_floor_db: float = 14.0  # below this at psnr_frac the fit is not working at all
    var_runaway: float = 1000.0  # phi_u's raw output above this many times the bound: running away (the demo: ~200x)
    var_frac: float = 0.3  # ... still so at this share of the run (early on, while colours are wrong, it is normal)
    var_psnr_db: float = 20.0  # ... and only while the training PSNR is below this (see `update`)
    acc_full: float = 0.985  # mean opacity above this on an unmasked object: geometry paints the backdrop
    camera_every: int = 250  # steps between checks of the SDF at the camera centres


@dataclass
class HealthCheck:
    cfg: object
    scene: object
    hc: HealthConfig = field(default_factory=HealthConfig)
    said: dict[str, str] = field(default_factory=dict)
    _psnr: list[tuple[int, float]] = field(default_factory=list)

    def _warn(self, key: str, text: str) -> list[str]:
        if key in self.said:
            return []
        self.said[key] = text
        return [text]

    def _causes(self) -> str:
        c, s = self.cfg, self.scene
        if s.kind == "object" and not s.has_masks() and c.render.background == "none":
            return ("the object has no masks and no background model (rays that miss it composite to black); "
                    "try --set render.background=nerf++ or constant")
        if s.kind == "object":
            return ("the region of interest may miss the object (check the normalisation radius in `neudon prepare`'s "
                    "summary), or this is a room / open scene (try --kind indoor or outdoor)")
        return "wrong scene kind or region of interest (see `neudon prepare`'s summary), or cameras inside the solid"

    def seed(self, records: list[dict]) -> None:
        """A resumed run: the PSNR history of the steps already logged, so "it was X dB at the start" means the
        run's start, not the resume's (a resume at step 1301 of lego said so at step 1500 of a healthy fit)."""
        for r in records:
            if isinstance(r.get("step"), int) and isinstance(r.get("psnr"), (int, float)) and np.isfinite(r["psnr"]):
                self._psnr.append((int(r["step"]), float(r["psnr"])))

    def update(self, step: int, rec: dict, trainer=None) -> list[str]:
        """-> new warnings (each problem once)."""
        out: list[str] = []
        hc, iters = self.hc, self.cfg.train.iters
        if "psnr" in rec and np.isfinite(rec["psnr"]):
            self._psnr.append((step, float(rec["psnr"])))
        if step < hc.min_step:
            return out
        # PSNR does not rise
        if step >= hc.psnr_frac * iters and len(self._psnr) >= 8:
            vals = np.array([p for _, p in self._psnr])
            k = max(2, len(vals) // 8)
            first, last = float(np.median(vals[:k])), float(np.median(vals[-k:]))
            if last < hc.psnr_floor_db or last < first + hc.psnr_rise_db:
                out += self._warn("psnr", f"training PSNR is {last:.1f} dB at step {step} (it was {first:.1f} dB at the "
                                          f"start): the fit is not working. Likely cause: {self._causes()}")
        # phi_u's own output running away (the bound keeps what is used finite; this says why it is pinned there)
        # Only beside a failing fit: on healthy runs phi_u asks for far more than its bound too, so alone it is the
        # method's normal state at the cpu profile, not news a user can act on (examples/design-notes.md).
        cap, raw = rec.get("var_cap", 0.0), rec.get("var_raw_mean", 0.0)
        failing = bool(self._psnr) and float(np.median([p for _, p in self._psnr[-8:]])) < hc.var_psnr_db
        if cap and raw > hc.var_runaway * cap and step >= hc.var_frac * iters and failing:
            why = self._causes() if self._psnr and self._psnr[-1][1] < self.hc.psnr_floor_db else (
                "colour the surface cannot explain: exposure or white-balance changes between the photos, reflections, "
                "or a background the model lacks")
            out += self._warn("var", f"the SDF variance runs away (phi_u asks for {raw:.3g}, {raw / cap:.0f}x its bound "
                                     f"{cap:.3g}) at step {step}; the bound holds it, so the uncertainty is saturated "
                                     f"there. Likely cause: {why}")
        # a learned global scale that grows instead of sharpening
        if self.cfg.schedule.s_learned and rec.get("s_mean", 0.0) > 2.0 * self.cfg.schedule.s_start:
            out += self._warn("scale", f"the learned density scale grew to {rec['s_mean']:.3g} (start "
                                       f"{self.cfg.schedule.s_start:.3g}) by step {step}: the surface blurs instead of "
                                       f"sharpening. Likely cause: {self._causes()}")
        # every ray opaque on an unmasked object: the backdrop is painted with geometry
        if (self.scene.kind == "object" and not self.scene.has_masks() and rec.get("acc_mean", 0.0) > hc.acc_full):
            out += self._warn("acc", f"{rec['acc_mean']:.1%} mean opacity at step {step}: nearly every ray ends on the "
                                     f"surface, also those that should see the backdrop. Likely cause: "
                                     f"the scene radius is too small for the object, or {self._causes()}")
        # cameras inside the solid
        if trainer is not None and step % hc.camera_every == 0:
            share = cameras_inside(trainer)
            if share > 0:
                out += self._warn("cameras", f"{share:.0%} of the cameras are inside the solid at step {step} (negative SDF "
                                             f"at their centres): their rays end at the first sample. Likely cause: "
                                             f"{self._causes()}")
        return out


@torch.no_grad()
def cameras_inside(trainer) -> float:
    """Share of the training cameras whose centre has a negative SDF."""
    c = trainer.scene.normalization.to_normalized(trainer.scene.camera_centers())
    x = torch.as_tensor(c, dtype=torch.float32, device=trainer.device)
    inside = x.norm(dim=-1) < 1.0 if trainer.scene.kind != "indoor" else (x.abs() <= 1.0).all(-1)
    if not bool(inside.any()):
        return 0.0  # cameras outside the region of interest: the field there is not trained
    f = trainer.fields.geometry.sdf(x[inside]).reshape(-1)
    return float((f < 0).float().sum() / x.shape[0])
