"""Which background model a run gets, decided from what the scene has, not from its kind alone.

- masked objects: none (the mask loss holds the silhouette; the colour behind is the masked-out median);
- objects without masks on a plain backdrop (the images' borders are one colour): a learned constant;
- objects without masks in a real surrounding, and outdoor scenes: NeRF++ outside the unit sphere;
- indoor scenes: none (the room closes around the cameras).
Without a background model an unmasked object's rays that miss it composite to black, and the SDF has to
paint the backdrop with geometry and its variance runs away; that is the failure this avoids (examples/design-notes.md).
A choice recorded in scene.json (`prepare --bg-model`) or given with `--set render.background=` wins.
"""

from __future__ import annotations

import numpy as np

from ..scene.backdrop import PLAIN_TOL, border_pixels, plain_backdrop
from ..scene.model import Scene


def backdrop_mask(img: np.ndarray, tol: float = PLAIN_TOL) -> np.ndarray:
    """(H, W) bool: the plain backdrop seen in this image, i.e. pixels within `tol` of the image's own border
    median that connect to the border through such pixels. A white part inside the object is not reached,
    so only free space in front of the backdrop is claimed (a shadow on it breaks the connection: unclaimed)."""
    import cv2

    med = np.median(border_pixels(img), axis=0)
    near = (np.abs(img - med).max(axis=-1) <= tol).astype(np.uint8)
    n, lab = cv2.connectedComponents(near, connectivity=4)  # label 0: the pixels not near the backdrop colour
    keep = np.zeros(n, dtype=bool)
    keep[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = True
    keep[0] = False
    return keep[lab]


def choose_background(requested: str, scene: Scene) -> tuple[str, str, tuple[float, float, float] | None]:
    """-> (model, why, initial colour for `constant` or None)."""
    if requested != "auto":
        return requested, "set in the config", None
    if scene.background is not None:
        return scene.background, "recorded in scene.json", None
    if scene.kind == "outdoor":
        return "nerf++", "outdoor scene", None
    if scene.kind == "indoor":
        return "none", "indoor scene (closed around the cameras)", None
    if scene.has_masks():
        return "none", "object with masks (mask loss, masked-out colour behind it)", None
    plain, med, share = plain_backdrop(scene)
    if plain:
        rgb = tuple(float(c) for c in med)
        return "constant", (f"object without masks on a plain backdrop ({share:.0%} of the image borders within "
                            f"{PLAIN_TOL} of ({rgb[0]:.2f}, {rgb[1]:.2f}, {rgb[2]:.2f}))"), rgb
    return "nerf++", f"object without masks in a real surrounding (image borders {share:.0%} plain)", None


def resolve_background(cfg, scene: Scene) -> str:
    """Replace `render.background = auto` by the choice for this scene, and give a `constant` background
    without `render.bg_init` the images' border colour (in place); -> the reason, for the run header ("" when
    the config was already resolved, e.g. a saved run's)."""
    if cfg.render.background != "auto" and not (cfg.render.background == "constant" and not cfg.render.bg_init):
        return ""
    model, why, rgb = choose_background(cfg.render.background, scene)
    cfg.render.background = model
    if model == "constant" and not cfg.render.bg_init:
        cfg.render.bg_init = rgb if rgb is not None else tuple(float(c) for c in plain_backdrop(scene)[1])
    return why
