"""Held-out views of a trained run: where the image error is, not only how large (`neudon eval RUN --views`).

Why: one held-out PSNR hides whether the object or its surroundings fail, and whether the camera's exposure
changed between photos (which no reconstruction can predict). Each view is split into the pixels the SDF
covers (opacity > 0.5) and the rest (the background model, or nothing), scored inside the masks where the
scene has them, and scored again after a per-channel gain and offset fitted on the left half of the photo
and scored on the right half (NeRF-W's protocol for appearance that varies per image).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

SURFACE_OPACITY = 0.5  # a pixel is the surface's where the SDF's accumulated opacity passes this
PICTURE_ROWS = 8  # views in views.png (spread over the held-out ones; the table has them all)


@dataclass
class ViewScore:
    frame: int
    name: str
    psnr: float
    ssim: float
    psnr_mask: float | None  # inside the scene's mask (None: no mask)
    surface_share: float  # share of the pixels the SDF covers
    psnr_surface: float | None  # those pixels (None: none)
    psnr_rest: float | None  # the others: background model or empty space (None: none)
    psnr_right: float | None  # the right half as rendered (inside the mask where there is one)
    psnr_right_exposure: float | None  # the same after a gain and offset per channel fitted on the left half


def psnr(a: np.ndarray, b: np.ndarray, where: np.ndarray | None = None) -> float | None:
    se = ((np.clip(a, 0, 1) - b) ** 2).mean(-1)
    if where is not None:
        if not where.any():
            return None
        se = se[where]
    return float(-10.0 * math.log10(max(float(se.mean()), 1e-12)))


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM over the channels (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5, K = 0.01, 0.03)."""
    import cv2

    c1, c2 = 0.01**2, 0.03**2
    x, y = np.clip(a, 0, 1).astype(np.float64), np.asarray(b, np.float64)
    blur = lambda v: cv2.GaussianBlur(v, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)  # noqa: E731
    mx, my = blur(x), blur(y)
    vx, vy, cxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(s.mean())


def exposure_fit(render: np.ndarray, photo: np.ndarray, fit: np.ndarray) -> np.ndarray:
    """render with photo ~ gain * render + offset per channel, least squares over the pixels `fit`."""
    out = np.empty_like(render)
    for c in range(render.shape[-1]):
        r, p = render[..., c][fit], photo[..., c][fit]
        A = np.stack([r, np.ones_like(r)], 1)
        (g, o), *_ = np.linalg.lstsq(A, p, rcond=None)
        out[..., c] = g * render[..., c] + o
    return out


def score_view(frame: int, name: str, render: dict[str, np.ndarray], mask: np.ndarray | None) -> ViewScore:
    rgb, gt = np.clip(render["rgb"], 0, 1), render["gt"]
    H, W = gt.shape[:2]
    acc = render.get("acc")
    surf = acc > SURFACE_OPACITY if acc is not None else np.ones((H, W), bool)
    left = np.zeros((H, W), bool)
    left[:, : W // 2] = True
    region = np.ones((H, W), bool) if mask is None else mask  # a masked scene is judged inside its masks
    fit, right = left & region, ~left & region
    exposed = exposure_fit(rgb, gt, fit) if fit.sum() >= 16 else rgb
    return ViewScore(frame=frame, name=name, psnr=psnr(rgb, gt), ssim=ssim(rgb, gt),
                     psnr_mask=None if mask is None else psnr(rgb, gt, mask),
                     surface_share=float(surf.mean()), psnr_surface=psnr(rgb, gt, surf), psnr_rest=psnr(rgb, gt, ~surf),
                     psnr_right=psnr(rgb, gt, right), psnr_right_exposure=psnr(exposed, gt, right))


def mean_score(rows: list[ViewScore]) -> dict[str, float | None]:
    """Mean over views of each figure (PSNR as the mean of per-view dB, as the held-out PSNR of `fit`)."""
    out: dict[str, float | None] = {}
    for k in (f.name for f in fields(ViewScore) if f.name not in ("frame", "name")):
        v = [getattr(r, k) for r in rows if getattr(r, k) is not None]
        out[k] = float(np.mean(v)) if v else None
    return out


def error_map(render: dict[str, np.ndarray], mask: np.ndarray | None = None, vmax: float = 0.25) -> np.ndarray:
    """|render - photo| coloured; outside a mask (what a masked scene does not reconstruct) grey."""
    import matplotlib

    e = np.abs(np.clip(render["rgb"], 0, 1) - render["gt"]).mean(-1)
    out = matplotlib.colormaps["inferno"](np.clip(e / vmax, 0, 1))[..., :3]
    if mask is not None:
        out[~mask] = 0.35
    return out


def picture(renders: list[tuple[ViewScore, dict[str, np.ndarray], np.ndarray | None]], path: Path) -> Path:
    """One row per view: photo | render | |error| | normals, titled with the view's figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..atomic import write_with

    h, w = renders[0][1]["gt"].shape[:2]
    cols = 4
    fig, axes = plt.subplots(len(renders), cols, figsize=(cols * 2.6 * w / max(h, 1), 2.7 * len(renders)), dpi=100,
                             squeeze=False)
    for row, (s, r, mask) in zip(axes, renders):
        fg = (r["acc"] > SURFACE_OPACITY)[..., None] if "acc" in r else 1.0
        normal = np.clip(r["normal_cam"] * np.array([0.5, -0.5, -0.5]) + 0.5, 0, 1) * fg
        extra = "" if s.psnr_mask is None else f", {s.psnr_mask:.2f} in mask"
        panels = [(f"photo {s.name}", r["gt"]), (f"render {s.psnr:.2f} dB{extra}", np.clip(r["rgb"], 0, 1)),
                  ("|error| (0-0.25)" + ("" if mask is None else ", grey: outside the mask"), error_map(r, mask)),
                  ("normals", normal)]
        for ax, (title, img) in zip(row, panels):
            ax.imshow(img)
            ax.set_title(title, fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
    return path


def evaluate_views(run_dir: str | Path, out_dir: str | Path, n_views: int = 0, width: int = 0,
                   device: str | None = None, on_view: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Render the run's held-out views (all, or `n_views` spread over them), score each, and write
    OUT/views.json and OUT/views.png. -> the JSON's content."""
    from ..atomic import write_json
    from ..errors import InputError
    from ..train.trainer import Trainer

    run_dir, out = Path(run_dir), Path(out_dir)
    tr = Trainer.from_run(run_dir, device)
    test = tr.held_out(n_views)
    if not test:
        raise InputError(f"{run_dir}: the scene {tr.scene.root} has no held-out views (split 'test')")
    rows: list[ViewScore] = []
    renders = []  # only those the picture shows: a 12 MP capture's maps are large
    shown = {int(round(i)) for i in np.linspace(0, len(test) - 1, min(len(test), PICTURE_ROWS))}
    size = None
    for k, fi in enumerate(test):
        r = tr.render_image(fi, width or tr.eval_width(fi))
        mask = tr.view_mask(fi, r["gt"].shape[:2])
        s = score_view(fi, Path(tr.scene.frames[fi].file).stem, r, mask)
        rows.append(s)
        size = list(r["gt"].shape[:2][::-1])
        if k in shown:
            renders.append((s, r, mask))
        if on_view is not None:
            on_view(k + 1, len(test))
    out.mkdir(parents=True, exist_ok=True)
    pic = picture(renders, out / "views.png")
    res = {"run": str(run_dir), "step": tr.step_i, "views": [asdict(r) for r in rows], "mean": mean_score(rows),
           "size": size, "picture": str(pic)}
    write_json(out / "views.json", res)
    return res
