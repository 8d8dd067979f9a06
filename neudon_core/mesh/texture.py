"""Bake the colour field into a UV texture (xatlas charts, the colour network sampled once per texel).

Why: vertex colours carry one colour per vertex, so a decimated mesh loses the photo's detail; Blender, game
engines and web viewers expect a textured OBJ / GLB. Each texel is traced back to its point on the surface
(open3d's ray caster on the flattened atlas gives the face and barycentrics) and coloured there the same way
vertex colours are (`attributes.vertex_attributes`: view direction -n, mean appearance embedding), so the
two exports agree wherever the colour varies slowly across a face.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..progress import console


@dataclass
class TexturedMesh:
    vmapping: np.ndarray  # (V',) index of the input vertex each atlas vertex copies
    faces: np.ndarray  # (F, 3) faces over the atlas vertices
    uv: np.ndarray  # (V', 2) in [0, 1], v up (OBJ / glTF after trimesh's flip)
    image: np.ndarray  # (H, W, 3) uint8, row 0 at the top
    coverage: float  # share of texels inside some chart


def uv_atlas(vertices: np.ndarray, faces: np.ndarray, size: int, padding: int = 2):
    """(vmapping, faces, uv, width, height): xatlas charts packed into about size x size texels."""
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding, pack.bilinear = int(size), int(padding), True
    atlas.generate(chart_options=xatlas.ChartOptions(), pack_options=pack)
    vmapping, new_faces, uv = atlas[0]
    return (np.asarray(vmapping, np.int64), np.asarray(new_faces, np.int64), np.asarray(uv, np.float64),
            int(atlas.width), int(atlas.height))


def texel_surface_points(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, width: int, height: int):
    """For every texel centre inside a chart: (texel flat indices, 3D points on the mesh)."""
    import open3d as o3d

    flat = np.zeros((len(uv), 3), np.float32)  # the atlas as a mesh in the z = 0 plane, image rows down
    flat[:, 0] = uv[:, 0] * width
    flat[:, 1] = (1.0 - uv[:, 1]) * height
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(flat), o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    ys, xs = np.mgrid[0:height, 0:width]
    rays = np.zeros((height * width, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = xs.ravel() + 0.5, ys.ravel() + 0.5, 1.0, -1.0
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    inside = prim != np.iinfo(np.uint32).max
    idx = np.nonzero(inside)[0]
    bc = hit["primitive_uvs"].numpy()[idx].astype(np.float64)  # weights of the face's 2nd and 3rd vertex
    tri = faces[prim[idx]]
    w0 = 1.0 - bc[:, 0] - bc[:, 1]
    pts = (w0[:, None] * vertices[tri[:, 0]] + bc[:, :1] * vertices[tri[:, 1]] + bc[:, 1:] * vertices[tri[:, 2]])
    return idx, pts


def pad_charts(image: np.ndarray, filled: np.ndarray, rings: int = 4) -> np.ndarray:
    """Grow each chart's colours a few texels outward so bilinear lookups at seams do not read the gap."""
    import cv2

    img = image.astype(np.float32)
    m = filled.astype(np.float32)
    k = np.ones((3, 3), np.float32)
    for _ in range(rings):
        s = cv2.filter2D(img * m[..., None], -1, k, borderType=cv2.BORDER_CONSTANT)
        c = cv2.filter2D(m, -1, k, borderType=cv2.BORDER_CONSTANT)
        new = (c > 0) & (m == 0)
        img[new] = s[new] / c[new][:, None]
        m[new] = 1.0
    if (m == 0).any() and (m > 0).any():
        img[m == 0] = img[m > 0].mean(0)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def bake_texture(field: Any, vertices: np.ndarray, faces: np.ndarray, size: int = 2048,
                 progress: bool = True) -> TexturedMesh:
    """UV-unwrap the mesh (normalised frame, where the field lives) and colour every covered texel."""
    from .attributes import vertex_attributes

    if len(faces) > 2_000_000:
        console.print(f"[yellow]note:[/] unwrapping {len(faces):,} faces takes a while; --target-faces shrinks "
                      "the mesh first", highlight=False)
    vmapping, new_faces, uv, w, h = uv_atlas(vertices, faces, size)
    av = np.asarray(vertices, np.float64)[vmapping]
    idx, pts = texel_surface_points(av, new_faces, uv, w, h)
    cols, _ = vertex_attributes(field, pts, colors=True, uncertainty=False, progress=progress)
    image = np.zeros((h * w, 3), np.uint8)
    filled = np.zeros(h * w, bool)
    if cols is not None:
        image[idx] = cols
        filled[idx] = True
    image = pad_charts(image.reshape(h, w, 3), filled.reshape(h, w))
    return TexturedMesh(vmapping, new_faces, uv, image, float(filled.mean()))


def write_textured(path, vertices_world: np.ndarray, tex: TexturedMesh, comment: str):
    """OBJ (+ .mtl + .png beside it, all written atomically) or GLB (texture embedded), by suffix."""
    from pathlib import Path

    import trimesh
    from PIL import Image

    from ..atomic import write_bytes, write_with
    from ..errors import ConfigError

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".obj", ".glb"):
        raise ConfigError(f"{path}: a textured mesh is written as .obj (with .mtl and .png) or .glb")
    image = Image.fromarray(tex.image)
    white = [255, 255, 255, 255]  # the texture is the colour: no grey diffuse factor on top of it
    material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=white, ambient=white, specular=[0, 0, 0, 255])
    visual = trimesh.visual.TextureVisuals(uv=tex.uv, material=material)
    m = trimesh.Trimesh(np.asarray(vertices_world, np.float64)[tex.vmapping], tex.faces, visual=visual, process=False)
    if ext == ".glb":
        return write_with(path, lambda tmp: m.export(str(tmp), file_type="glb"))
    from trimesh.exchange.obj import export_obj

    text, files = export_obj(m, include_texture=True, return_texture=True, mtl_name=f"{path.stem}.mtl",
                             include_color=False, header=None)
    png_name = f"{path.stem}.png"
    for name, data in files.items():  # the .mtl names the texture trimesh chose: give it ours
        if name.lower().endswith(".mtl"):
            mtl = data.decode()
            for other in files:
                if other != name and not other.lower().endswith(".mtl"):
                    mtl = mtl.replace(other, png_name)
            write_bytes(path.with_name(name), mtl.encode())
        else:
            write_bytes(path.with_name(png_name), data)
    return write_bytes(path, (f"# {comment}\n" + text).encode())
