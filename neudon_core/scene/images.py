"""Image IO with clear errors: every unreadable or truncated file is reported by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".exr", ".webp")


def is_image_file(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in IMAGE_EXTS and not p.name.startswith(".")


def _imread(path: Path, flags: int) -> np.ndarray:
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # a bad file is our one-line error, not libpng's
    if not path.is_file():
        raise InputError(f"{path}: image file is missing")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise InputError(f"{path}: unreadable or truncated image")
    return img


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) without decoding the full image where possible."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except ImportError:
        pass
    except Exception:
        raise InputError(f"{path}: unreadable or truncated image") from None
    img = _imread(path, -1)
    return int(img.shape[1]), int(img.shape[0])


def resize_area(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-averaged resize (the right filter for shrinking: each new pixel is the mean of the old ones)."""
    import cv2

    if img.shape[1] == width and img.shape[0] == height:
        return img
    out = cv2.resize(img, (int(width), int(height)), interpolation=cv2.INTER_AREA)
    return out.reshape(int(height), int(width), *img.shape[2:])


def read_rgb(path: Path) -> np.ndarray:
    """RGB float32 in [0,1]; an alpha channel is dropped (use `read_rgba` to keep it)."""
    import cv2

    img = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    img = _to_float(img)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., 2::-1][..., :3] if img.shape[2] >= 3 else np.repeat(img[..., :1], 3, 2))


def read_rgba(path: Path) -> np.ndarray:
    """RGBA float32 in [0,1] (alpha 1 where the file has none)."""
    import cv2

    img = _to_float(_imread(Path(path), cv2.IMREAD_UNCHANGED))
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    rgb = img[..., 2::-1] if img.shape[2] >= 3 else np.repeat(img[..., :1], 3, 2)
    a = img[..., 3:4] if img.shape[2] == 4 else np.ones_like(rgb[..., :1])
    return np.ascontiguousarray(np.concatenate([rgb[..., :3], a], axis=2))


def read_mask(path: Path) -> np.ndarray:
    import cv2

    m = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m[..., 3] if m.shape[2] == 4 else m.max(axis=2)
    return m > (0.5 * np.iinfo(m.dtype).max if np.issubdtype(m.dtype, np.integer) else 0.5)


def write_image(path: Path, rgb: np.ndarray) -> Path:
    """Write float [0,1] or uint8 RGB(A)/gray atomically; format from the extension."""
    import cv2

    from ..atomic import atomic_path

    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[..., ::-1]
    elif a.ndim == 3 and a.shape[2] == 4:
        a = a[..., [2, 1, 0, 3]]
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(Path(path).suffix or ".png", np.ascontiguousarray(a))
        if not ok:
            raise InputError(f"{path}: could not encode image")
        tmp.write_bytes(buf.tobytes())
    return Path(path)


def _to_float(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    return img.astype(np.float32)


# ---- depth maps (priors): float32 z-depth in world units, 0 = no value ----------------------------

def read_source_depth(path: Path, unit: float) -> np.ndarray:
    """A dataset's depth map (16-bit PNG / TIFF in `unit` world units per count, .npy or .exr as floats
    times `unit`) -> float32 world-unit z-depth; non-finite and negative values become 0 (no value)."""
    import cv2

    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except Exception:
            raise InputError(f"{path}: unreadable depth map (.npy of floats expected)") from None
    else:
        d = _imread(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    d = np.asarray(d)
    if d.ndim == 3:
        d = d[..., 0]
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
        raise InputError(f"{path}: a depth map must be one channel of numbers")
    if d.size == 0:
        raise InputError(f"{path}: the depth map is empty ({d.shape[1]}x{d.shape[0]})")
    d = d.astype(np.float64) * float(unit)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d.astype(np.float32)


def write_depth(path: Path, depth: np.ndarray) -> Path:
    from ..atomic import write_npy

    return write_npy(path, np.asarray(depth, dtype=np.float32))


def read_depth(path: Path) -> np.ndarray:
    """A scene's depth map (written by `write_depth`); never unpickles."""
    try:
        d = np.load(Path(path), allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: depth file is missing") from None
    except Exception:
        raise InputError(f"{path}: unreadable depth map") from None
    if d.ndim != 2:
        raise InputError(f"{path}: depth map must be HxW, got shape {d.shape}")
    d = d.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def depth_size(path: Path) -> tuple[int, int]:
    """(width, height) of a scene depth map from its header."""
    try:
        d = np.load(Path(path), mmap_mode="r", allow_pickle=False)
    except Exception:
        raise InputError(f"{path}: unreadable depth map") from None
    if d.ndim != 2:
        raise InputError(f"{path}: depth map must be HxW, got shape {d.shape}")
    return int(d.shape[1]), int(d.shape[0])
