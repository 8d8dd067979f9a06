"""What the built-in synthetic scenes are made of: shapes, part labels and albedo, in the normalised frame.

Everything here is a pure function of a 3-D point (normalised coordinates), so the renderer and the
re-render test compute exactly the same thing from the stored mesh. The generator maps world points to
this frame with the scene's fixed normalisation before calling these functions.

Object: a bumpy blob fused onto a rounded pedestal, a tilted torus on top, a spherical dent carved into
the blob's side (concave), smooth fillets where the parts meet. The pedestal and the blob carry
high-frequency procedural colour; the torus and the dent are textureless (constant albedo).

Room: the closed air volume of a box room (plain walls and ceiling, a plank floor) with a rug, a
table with a box on it, a plain cabinet and a striped ball; the mesh bounds the air, so its normals
point into the room and it has no hidden faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ---- signed distance primitives (numpy, (N,3) -> (N,)) -------------------------------------------------


def sd_sphere(p: np.ndarray, c, r: float) -> np.ndarray:
    return np.linalg.norm(p - np.asarray(c), axis=-1) - r


def sd_box(p: np.ndarray, lo, hi) -> np.ndarray:
    """Exact SDF of the axis-aligned box [lo, hi] (negative inside)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    q = np.abs(p - (lo + hi) / 2) - (hi - lo) / 2
    qp = np.maximum(q, 0.0)
    return np.sqrt(np.einsum("ij,ij->i", qp, qp)) + np.minimum(q.max(axis=-1), 0.0)


def sd_round_cylinder(p: np.ndarray, c, radius: float, half_h: float, rounding: float) -> np.ndarray:
    q = p - np.asarray(c)
    d0 = np.sqrt(q[:, 0] ** 2 + q[:, 1] ** 2) - radius + rounding
    d1 = np.abs(q[:, 2]) - half_h + rounding
    outside = np.sqrt(np.maximum(d0, 0) ** 2 + np.maximum(d1, 0) ** 2)
    return np.minimum(np.maximum(d0, d1), 0.0) + outside - rounding


def sd_torus(p: np.ndarray, c, R: float, r: float, rot: np.ndarray) -> np.ndarray:
    """Torus around the local z axis; `rot` maps local to normalised coordinates."""
    q = (p - np.asarray(c)) @ rot  # normalised -> local (rot is orthonormal)
    xy = np.sqrt(q[:, 0] ** 2 + q[:, 1] ** 2) - R
    return np.sqrt(xy**2 + q[:, 2] ** 2) - r


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum: a fillet of size ~k where two parts meet."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _rot_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


# ---- the object -----------------------------------------------------------------------------------------

OBJECT_PARTS = ("pedestal", "blob", "torus", "dent")
TEXTURELESS_OBJECT_PARTS = ("torus", "dent")
_TORUS_ROT = _rot_x(65.0)


def object_part_sdfs(p: np.ndarray) -> dict[str, np.ndarray]:
    """Per-part signed distances (normalised frame); the dent is the carving sphere."""
    p = np.asarray(p, dtype=np.float64)
    blob_c = np.array([0.0, 0.0, -0.15])
    q = p - blob_c
    bumps = 0.022 * np.sin(9.0 * q[:, 0] + 0.3) * np.sin(8.0 * q[:, 1] + 1.1) * np.sin(7.0 * q[:, 2] + 0.7)
    return {
        "pedestal": sd_round_cylinder(p, (0.0, 0.0, -0.61), 0.5, 0.09, 0.035),
        "blob": np.linalg.norm(q, axis=-1) - 0.36 + bumps,
        "torus": sd_torus(p, (0.0, 0.0, 0.38), 0.3, 0.085, _TORUS_ROT),
        "dent": sd_sphere(p, (0.31, -0.17, -0.08), 0.16),
    }


def object_sdf(p: np.ndarray) -> np.ndarray:
    d = object_part_sdfs(p)
    body = smooth_min(smooth_min(d["pedestal"], d["blob"], 0.08), d["torus"], 0.05)
    return -smooth_min(-body, d["dent"], 0.03)  # smooth subtraction of the dent


def object_mesh(resolution: int = 192, extent: float = 0.95):
    """Watertight, consistently wound mesh of `object_sdf`'s zero level set (normalised frame)."""
    import trimesh
    from skimage.measure import marching_cubes

    xs = np.linspace(-extent, extent, resolution)
    vol = np.empty((resolution, resolution, resolution))
    yz = np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1).reshape(-1, 2)
    for i, x in enumerate(xs):  # slab by slab: bounded memory
        vol[i] = object_sdf(np.concatenate([np.full((len(yz), 1), x), yz], axis=1)).reshape(resolution, resolution)
    vol[vol == 0.0] = 1e-9  # keep marching cubes away from exact zeros (degenerate triangles)
    step = xs[1] - xs[0]
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(step, step, step))
    mesh = trimesh.Trimesh(verts - extent, faces, process=True)
    _finish(mesh, outward=True)
    return mesh


def _pedestal_texture(p: np.ndarray) -> np.ndarray:
    """Soft 3-D checker in two colours times angular stripes."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    s = np.sin(np.pi * x / 0.07) * np.sin(np.pi * y / 0.07) * np.sin(np.pi * z / 0.07)
    t = (0.5 + 0.5 * np.tanh(8.0 * s))[:, None]
    ang = 0.5 + 0.5 * np.sin(14.0 * np.arctan2(y, x))
    col = (1 - t) * np.array([0.85, 0.25, 0.15]) + t * np.array([0.95, 0.85, 0.35])
    return col * (0.75 + 0.25 * ang)[:, None]


def _blob_texture(p: np.ndarray) -> np.ndarray:
    """Band-limited "noise" (a few fixed sinusoids per channel): colourful marbling."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    n1 = np.sin(23.0 * x + 11.0 * y + 1.0) + np.sin(17.0 * y - 19.0 * z + 2.0) + np.sin(29.0 * z + 13.0 * x + 0.5)
    n2 = np.sin(31.0 * x - 7.0 * z + 0.3) + np.sin(27.0 * y + 21.0 * x + 1.7)
    return np.stack(
        [0.5 + 0.22 * n1 / 1.5, 0.45 + 0.3 * np.tanh(1.5 * n2), 0.6 - 0.2 * n1 / 1.5 + 0.1 * np.sin(40.0 * z)], axis=1
    )


_OBJECT_ALBEDO = {
    "pedestal": _pedestal_texture,
    "blob": _blob_texture,
    "torus": (0.62, 0.66, 0.74),  # textureless
    "dent": (0.78, 0.7, 0.52),  # textureless, concave
}


def object_albedo(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (N,3) and part index (N,) at surface points: the part is the one whose surface is nearest."""
    p = np.asarray(p, dtype=np.float64)
    d = object_part_sdfs(p)
    part = np.argmin(np.stack([np.abs(d[k]) for k in OBJECT_PARTS], axis=1), axis=1)
    return _paint(p, part, OBJECT_PARTS, _OBJECT_ALBEDO), part


def _paint(p: np.ndarray, part: np.ndarray, names, albedo: dict) -> np.ndarray:
    """Evaluate each part's albedo (a constant or a texture function) on that part's points only."""
    out = np.empty((len(p), 3))
    for i, k in enumerate(names):
        sel = part == i
        if not sel.any():
            continue
        a = albedo[k]
        out[sel] = a(p[sel]) if callable(a) else a
    return np.clip(out, 0.02, 0.95)


# ---- the room -------------------------------------------------------------------------------------------

ROOM_LO = np.array([-0.95, -0.75, -0.5])  # interior of the room (air), normalised frame
ROOM_HI = np.array([0.95, 0.75, 0.5])
ROOM_PARTS = ("shell", "rug", "table", "table_box", "cabinet", "ball")  # shell: walls, ceiling, floor
TEXTURELESS_ROOM_PARTS = ("walls", "ceiling", "cabinet")  # the shell's floor has planks
_FLOOR = ROOM_LO[2]


@dataclass(frozen=True)
class _Box:
    part: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def _room_boxes() -> list[_Box]:
    f = _FLOOR
    top_z = (-0.2, -0.16)
    tx, ty = (0.2, 0.75), (-0.6, -0.15)
    leg = 0.045
    boxes = [
        _Box("rug", (-0.55, -0.4, f), (0.1, 0.27, f + 0.018)),
        _Box("table", (tx[0], ty[0], top_z[0]), (tx[1], ty[1], top_z[1])),
        _Box("table_box", (0.38, -0.5, top_z[1]), (0.56, -0.3, top_z[1] + 0.12)),
        _Box("cabinet", (-0.88, 0.3, f), (-0.6, 0.68, f + 0.36)),
    ]
    for x0 in (tx[0], tx[1] - leg):
        for y0 in (ty[0], ty[1] - leg):
            boxes.append(_Box("table", (x0, y0, f), (x0 + leg, y0 + leg, top_z[0])))
    return boxes


_BALL_C = np.array([-0.25, 0.45, _FLOOR + 0.13 + 0.002])  # resting just above the floor
_BALL_R = 0.13


def room_part_sdfs(p: np.ndarray) -> dict[str, np.ndarray]:
    """Per-part signed distances of the solids (shell: everything outside the room box)."""
    p = np.asarray(p, dtype=np.float64)
    d: dict[str, np.ndarray] = {"shell": -sd_box(p, ROOM_LO, ROOM_HI)}
    for b in _room_boxes():
        v = sd_box(p, b.lo, b.hi)
        d[b.part] = np.minimum(d[b.part], v) if b.part in d else v
    d["ball"] = sd_sphere(p, _BALL_C, _BALL_R)
    return d


def room_air_sdf(p: np.ndarray) -> np.ndarray:
    """Positive in the room's air: the distance to the nearest solid (a bound for camera placement)."""
    return np.min(np.stack(list(room_part_sdfs(p).values()), axis=1), axis=1)


def room_mesh():
    """Watertight mesh bounding the room's air (normals into the room), normalised frame.

    The box part is extracted exactly from a rectilinear grid through every box coordinate, so walls
    are flat and contacts (legs on the floor, box on the table) have no hidden faces; the ball is a
    separate closed component resting 2 mm-equivalent above the floor.
    """
    import trimesh

    boxes = _room_boxes()
    axes = []
    for a in range(3):
        vals = {float(ROOM_LO[a]), float(ROOM_HI[a])}
        for b in boxes:
            vals.update((float(b.lo[a]), float(b.hi[a])))
        axes.append(np.array(sorted(vals)))
    centres = [0.5 * (ax[1:] + ax[:-1]) for ax in axes]
    cx, cy, cz = np.meshgrid(*centres, indexing="ij")
    c = np.stack([cx, cy, cz], axis=-1)
    air = np.ones(c.shape[:3], dtype=bool)
    for b in boxes:
        inside = np.all((c > np.asarray(b.lo)) & (c < np.asarray(b.hi)), axis=-1)
        air &= ~inside
    air = np.pad(air, 1, constant_values=False)  # outside the room is solid
    n = [len(ax) for ax in axes]
    vid = np.arange(n[0] * n[1] * n[2]).reshape(n)
    grid_v = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    tris = []
    for a in range(3):
        b1, b2 = (a + 1) % 3, (a + 2) % 3
        lo_air = np.take(air, np.arange(0, air.shape[a] - 1), axis=a)
        hi_air = np.take(air, np.arange(1, air.shape[a]), axis=a)
        # strip the padding on the other two axes: faces live between padded cells along `a`
        sl = [slice(1, -1)] * 3
        sl[a] = slice(None)
        lo_air, hi_air = lo_air[tuple(sl)], hi_air[tuple(sl)]
        for sign, mask in ((+1, lo_air & ~hi_air), (-1, ~lo_air & hi_air)):
            idx = np.argwhere(mask)  # idx[a] = grid plane index along a; others = cell index
            if len(idx) == 0:
                continue

            def corner(d1: int, d2: int) -> np.ndarray:
                g = idx.copy()
                g[:, b1] += d1
                g[:, b2] += d2
                return vid[g[:, 0], g[:, 1], g[:, 2]]

            q00, q10, q11, q01 = corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)
            # normal must point into the air: -a direction when air is on the low side
            if sign > 0:
                tris += [np.stack([q00, q01, q11], 1), np.stack([q00, q11, q10], 1)]
            else:
                tris += [np.stack([q00, q10, q11], 1), np.stack([q00, q11, q01], 1)]
    faces = np.concatenate(tris)
    shell = trimesh.Trimesh(grid_v, faces, process=True)
    shell.remove_unreferenced_vertices()
    ball = trimesh.creation.icosphere(subdivisions=5, radius=_BALL_R)
    ball.apply_translation(_BALL_C)
    # an icosphere's normals point outward, i.e. into the air, as the shell's do
    mesh = trimesh.util.concatenate([shell, ball])
    _finish(mesh, outward=False)  # bounds the air: normals point into the room
    return mesh


def _wall_or_floor(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Plain walls and ceiling; the floor (the room box's upward faces) gets wooden planks."""
    x, y = p[:, 0], p[:, 1]
    out = np.tile(np.array([0.86, 0.84, 0.8]), (len(p), 1))
    floor = normal[:, 2] > 0.5
    plank = np.floor(y[floor] / 0.12)
    xf = x[floor]
    grain = 0.5 + 0.5 * np.sin(60.0 * xf + 3.7 * plank) * np.sin(9.0 * xf + 1.3 * plank)
    seam = np.clip(np.abs(np.sin(np.pi * y[floor] / 0.12)) * 6.0, 0.0, 1.0)
    wood = np.stack([0.55 + 0.15 * grain, 0.36 + 0.1 * grain, 0.2 + 0.05 * grain], 1)
    out[floor] = wood * (0.6 + 0.4 * seam)[:, None]
    return out


def _rug_texture(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    dia = 0.5 + 0.5 * np.sin(np.pi * (np.abs(x + 0.22) + np.abs(y + 0.07)) / 0.05)
    stripe = 0.5 + 0.5 * np.sign(np.sin(np.pi * x / 0.035))
    return np.stack([0.7 * dia + 0.2, 0.15 + 0.35 * stripe * (1 - dia), 0.25 + 0.5 * (1 - dia)], 1)


def _table_texture(p: np.ndarray) -> np.ndarray:
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    tg = 0.5 + 0.5 * np.sin(80.0 * x + 10.0 * np.sin(7.0 * y) + 5.0 * z)
    return np.stack([0.42 + 0.18 * tg, 0.26 + 0.1 * tg, 0.14 + 0.04 * tg], 1)


def _checker_texture(p: np.ndarray) -> np.ndarray:
    ck = np.floor(p / 0.03).sum(axis=1) % 2
    return np.where(ck[:, None] > 0, [0.2, 0.45, 0.85], [0.92, 0.9, 0.3])


def _ball_texture(p: np.ndarray) -> np.ndarray:
    q = p - _BALL_C
    lat = np.arcsin(np.clip(q[:, 2] / _BALL_R, -1, 1))
    lon = np.arctan2(q[:, 1], q[:, 0])
    bs = (np.floor(lat / 0.35) + np.floor(lon / (np.pi / 6))) % 2
    return np.where(bs[:, None] > 0, [0.9, 0.35, 0.25], [0.95, 0.95, 0.9])


def room_albedo(p: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (N,3) and part index (N,) at surface points of the room (the nearest part's surface)."""
    p = np.asarray(p, dtype=np.float64)
    d = room_part_sdfs(p)
    part = np.argmin(np.stack([np.abs(d[k]) for k in ROOM_PARTS], axis=1), axis=1)
    shell = part == ROOM_PARTS.index("shell")
    albedo = {
        "shell": lambda q: _wall_or_floor(q, normal[shell]),
        "rug": _rug_texture,
        "table": _table_texture,
        "table_box": _checker_texture,
        "cabinet": (0.45, 0.62, 0.55),  # textureless
        "ball": _ball_texture,
    }
    return _paint(p, part, ROOM_PARTS, albedo), part


# ---- shared -------------------------------------------------------------------------------------------


def _finish(mesh, outward: bool) -> None:
    """Merge, drop degenerate faces; `outward` flips a solid whose normals point inwards."""
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-12))
    mesh.remove_unreferenced_vertices()
    if outward and mesh.volume < 0:
        mesh.invert()
