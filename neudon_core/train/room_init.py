"""Start a room's SDF as the box its photos' lines outline, not as a sphere (ours, RGB only; issue 17).

Why: a surface of one colour is pinned only along its edges; between them the fit keeps what the
initialisation left (the built-in room's plain ceiling stays the inside-out sphere's dome, 0.35 too high, and
its walls bow with it). The junctions of floor, walls and ceiling are lines every photo shows, and
scene/line_points.py triangulates them along the Manhattan axes: the outermost well-supported cluster of line
points on each side of the cameras is that side's wall. The geometry network is fitted to the inside-out SDF of
that box before the first step, so plain walls start where their edges say they are.

Conservative by construction: a face comes only from a cluster beyond every camera (plus a margin); a side
with no such cluster is placed where the lines that run toward it end (the farthest end: the junctions of the
neighbouring walls stop at its corner), else keeps the sphere's reach; ghost lines (textured captures,
line_points' limit) can only push a face outward, i.e. back toward the sphere's behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

CAMERA_MARGIN = 0.05  # a face stays this far beyond every camera (normalised units)
SLAB = 0.02  # line points within this of a face position count for it
MIN_POINTS = 20  # ... and a face needs this many (a line is sampled every 0.01: a 0.2-long edge)
END_MARGIN = 0.03  # a line's segments stop short of the corner it runs into (0.02 on the built-in room)
FIT_STEPS = 400
FIT_BATCH = 8192
FIT_LR = 5e-3


@dataclass(frozen=True)
class RoomBox:
    axes: np.ndarray  # (3, 3) columns: the Manhattan axes (normalised frame = world rotation)
    lo: np.ndarray  # (3,) face positions along each axis
    hi: np.ndarray  # (3,)
    from_lines: tuple[bool, ...]  # per face (lo_0, hi_0, lo_1, ...): placed by line points, or the fallback


def _outer_face(q: np.ndarray, beyond: float, fallback: float, slab: float, min_points: int) -> tuple[float, bool]:
    """The outermost position >= `beyond` with `min_points` coordinates within `slab` below it (q: coordinates
    along the outward direction)."""
    q = np.sort(q[q >= beyond - slab])[::-1]
    for i in range(len(q) - min_points + 1):
        if q[i] - q[i + min_points - 1] <= slab:
            return max(float(np.median(q[i : i + min_points])), beyond), True
    return max(fallback, beyond), False


def room_box(points: np.ndarray, axes: np.ndarray, cameras: np.ndarray, fallback: float,
             margin: float = CAMERA_MARGIN, slab: float = SLAB, min_points: int = MIN_POINTS,
             ends: np.ndarray | None = None) -> RoomBox:
    """The box of `points` (normalised) along `axes` that holds every camera `margin` inside it. `ends[j]`: the
    coordinates along axis j where the lines running along it end (`line_ends`; a pointless side's fallback)."""
    pa, ca = np.asarray(points, np.float64) @ axes, np.asarray(cameras, np.float64) @ axes
    lo, hi, flags = np.zeros(3), np.zeros(3), []
    for j in range(3):
        for sign in (-1.0, 1.0):
            beyond = float((sign * ca[:, j]).max()) + margin
            fb = fallback
            if ends is not None and len(ends[j]):  # the farthest end of the lines along this axis
                fb = min(fallback, max(beyond, float((sign * np.asarray(ends[j])).max()) + END_MARGIN))
            v, ok = _outer_face(sign * pa[:, j], beyond, fb, slab, min_points)
            (hi if sign > 0 else lo)[j] = sign * v
            flags.append(ok)
    return RoomBox(np.asarray(axes, np.float64), lo, hi, tuple(flags))


def line_ends(lines, axes: np.ndarray) -> list[np.ndarray]:
    """Per axis j, the coordinates along it of both ends of every line that runs along it."""
    out: list[list[float]] = [[], [], []]
    for ln in lines:
        for t in ln.extent:
            out[ln.axis].append(float((ln.point + t * ln.direction) @ axes[:, ln.axis]))
    return [np.asarray(v) for v in out]


def box_sdf(x: torch.Tensor, box: RoomBox) -> torch.Tensor:
    """Inside-out SDF of the box: the distance to the nearest face inside (free space, > 0), negative outside
    (exact inside, and outside except near its edges and corners)."""
    a = torch.as_tensor(box.axes, dtype=x.dtype, device=x.device)
    lo = torch.as_tensor(box.lo, dtype=x.dtype, device=x.device)
    hi = torch.as_tensor(box.hi, dtype=x.dtype, device=x.device)
    q = x @ a
    inside = torch.minimum(q - lo, hi - q).min(-1).values
    out = torch.sqrt((torch.clamp(lo - q, min=0) ** 2 + torch.clamp(q - hi, min=0) ** 2).sum(-1))
    return torch.where(out > 0, -out, inside)


def fit_to_box(geometry, box: RoomBox, device: torch.device, steps: int | None = None, seed: int = 0) -> float:
    """Regress phi_g's f onto the box's SDF (half the samples in the region, half near the faces); returns the
    final mean |f - f_box| near the faces."""
    g = torch.Generator(device="cpu").manual_seed(seed)
    from ..optim import LazyAdamW  # the hash grid's gradients are sparse

    params = [p for p in geometry.parameters() if p.requires_grad]
    opt = LazyAdamW(params, lr=FIT_LR, weight_decay=0.0)
    a = torch.as_tensor(box.axes, dtype=torch.float32)
    lo, hi = torch.as_tensor(box.lo, dtype=torch.float32), torch.as_tensor(box.hi, dtype=torch.float32)
    n_steps = FIT_STEPS if steps is None else steps
    err = float("nan")
    for k in range(n_steps):
        n = FIT_BATCH // 2
        x_any = torch.rand(n, 3, generator=g) * 2.4 - 1.2
        q = lo + torch.rand(n, 3, generator=g) * (hi - lo)  # a point of the box, snapped to a random face
        j = torch.randint(0, 3, (n,), generator=g)
        side = torch.rand(n, generator=g) < 0.5
        q[torch.arange(n), j] = torch.where(side, lo[j], hi[j])
        x_face = q @ a.T + torch.randn(n, 3, generator=g) * 0.03
        x = torch.cat([x_any, x_face]).to(device)
        target = box_sdf(x, box)
        f = geometry.sdf(x)
        loss = (f - target).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if k == n_steps - 1:  # read back once: a per-step float() would wait on the device every step
            err = float((f[n:] - target[n:]).detach().abs().mean())
    return err


def room_init(scene, fallback: float) -> tuple[RoomBox | None, str]:
    """The box the training photos' lines outline, or None (and why) where they outline none."""
    from ..scene.line_points import scene_lines

    train = [scene.frames[i] for i in scene.split_indices("train")]
    lf, pts, lines = scene_lines(scene, train)
    if lf is None:
        return None, "the photos' lines do not fix a Manhattan frame: inside-out sphere"
    cams = scene.normalization.to_normalized(scene.camera_centers())
    box = room_box(pts, lf.axes, cams, fallback, ends=line_ends(lines, lf.axes))
    if not any(box.from_lines):
        return None, f"no wall among the photos' {len(lines)} 3D lines: inside-out sphere"
    names = ("-x", "+x", "-y", "+y", "floor", "ceiling")  # x, y: the horizontal axes
    placed = ", ".join(n for n, ok in zip(names, box.from_lines) if ok)
    return box, (f"box from {len(lines)} 3D lines of the photos (faces {placed} on lines, the others where the "
                 f"lines toward them end, at most the sphere's reach {fallback:.2f}); extents "
                 f"{np.round(box.hi - box.lo, 2).tolist()} (normalised)")
