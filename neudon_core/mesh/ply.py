"""Binary little-endian PLY with colours and the per-vertex SDF variance, written atomically.

Written with numpy (header + structured arrays) so no extra dependency is needed; trimesh, open3d and
plyfile all read it. Layout: vertex x y z (float32), red green blue (uchar), sdf_variance (float32);
face vertex_indices as (uchar count, int32 x3) lists.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_with
from ..errors import InputError

VARIANCE = "sdf_variance"


def vertex_dtype(colors: bool, variance: bool) -> np.dtype:
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if variance:
        fields += [(VARIANCE, "<f4")]
    return np.dtype(fields)


FACE_DTYPE = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
_PLY_TYPES = {"<f4": "float", "u1": "uchar", "|u1": "uchar"}


def write_ply(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
    variance: np.ndarray | None = None,
    comment: str = "neudon mesh",
) -> Path:
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    vd = vertex_dtype(colors is not None, variance is not None)
    v = np.empty(len(vertices), dtype=vd)
    v["x"], v["y"], v["z"] = (vertices[:, i].astype(np.float32) for i in range(3))
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8)
        v["red"], v["green"], v["blue"] = c[:, 0], c[:, 1], c[:, 2]
    if variance is not None:
        v[VARIANCE] = np.asarray(variance, dtype=np.float32).reshape(-1)
    f = np.empty(len(faces), dtype=FACE_DTYPE)
    f["n"] = 3
    f["v"] = faces.astype(np.int32)
    header = ["ply", "format binary_little_endian 1.0", f"comment {comment}", f"element vertex {len(v)}"]
    for name in vd.names:
        header.append(f"property {_PLY_TYPES[vd[name].str]} {name}")
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    blob = ("\n".join(header) + "\n").encode("ascii")

    def _write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(blob)
            v.tofile(fh)
            f.tofile(fh)

    return write_with(path, _write)


_NP = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "uchar": "u1", "uint8": "u1",
       "char": "i1", "int8": "i1", "ushort": "<u2", "uint16": "<u2", "short": "<i2", "int16": "<i2",
       "uint": "<u4", "uint32": "<u4", "int": "<i4", "int32": "<i4"}


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read a binary little-endian triangle PLY (as written here): vertices, faces and every vertex property."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read PLY ({e.strerror})") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise InputError(f"{path}: only binary little-endian PLY is supported")
    elements: list[tuple[str, int, list]] = []
    for ln in lines:
        p = ln.split()
        if p and p[0] == "element":
            elements.append((p[1], int(p[2]), []))
        elif p and p[0] == "property":
            elements[-1][2].append(p[1:])
    off = end + len(b"end_header\n")
    out: dict[str, np.ndarray] = {}
    for name, count, props in elements:
        if name == "face":
            if len(props) != 1 or props[0][0] != "list":
                raise InputError(f"{path}: unsupported face layout")
            fd = np.dtype([("n", _NP[props[0][1]]), ("v", _NP[props[0][2]], (3,))])
            arr = np.frombuffer(data, dtype=fd, count=count, offset=off)
            if count and not (arr["n"] == 3).all():
                raise InputError(f"{path}: only triangle faces are supported")
            out["faces"] = arr["v"].astype(np.int64)
            off += fd.itemsize * count
        else:
            dt = np.dtype([(p[1], _NP[p[0]]) for p in props])
            arr = np.frombuffer(data, dtype=dt, count=count, offset=off)
            off += dt.itemsize * count
            if name == "vertex":
                out["vertices"] = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float64)
                for pn in dt.names:
                    out[pn] = arr[pn].copy()
    return out
