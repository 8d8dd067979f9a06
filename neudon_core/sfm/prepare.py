"""`neudon prepare IMAGES_DIR`: structure from motion with pycolmap, then a scene folder.

Phases: check every image (full decode) -> SIFT extraction -> matching (exhaustive, or sequential for video
frames / large sets) -> incremental mapping -> keep the largest model -> undistort to PINHOLE -> normalise
-> write the scene. The work happens in a temp workspace (database.db, sparse/); COLMAP's log is kept as
`SCENE/sfm.log`, its console chatter is hidden behind rich progress bars.
"""

from __future__ import annotations

import re
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import ConfigError, InputError
from ..progress import make_progress
from ..scene.model import Scene
from ..scene.formats.output import check_output, staged_scene
from ..scene.formats.colmap import load_reconstruction, reconstruction_to_scene
from ..scene.formats.common import ReaderOptions, check_images, list_images, require_count

MATCHERS = ("auto", "exhaustive", "sequential")
MAPPERS = ("incremental", "global")  # global: GLOMAP inside pycolmap (faster on large sets)
CAMERA_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE",
                 "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE")
_VIDEO_NAME = re.compile(r"(^|[_\-. ])(frame|frames|video|vid|clip)[_\-. ]?\d+|^\d{5,}$", re.IGNORECASE)


@dataclass
class SfmConfig:
    max_image_size: int = 1200  # SIFT runs on images downscaled to this (pixels, longest side)
    max_num_features: int = 8192
    matcher: str = "auto"  # auto: sequential above `sequential_above` images or for video-frame names
    sequential_above: int = 100
    sequential_overlap: int = 10
    camera_mode: str = "auto"  # auto (COLMAP groups by size + EXIF), single, per_image
    min_registered: int = 3
    min_registered_fraction: float = 0.5
    num_threads: int = -1  # -1: all cores
    camera_model: str = "SIMPLE_RADIAL"  # COLMAP's default; OPENCV for phones with strong distortion
    mapper: str = "incremental"
    masks: Path | None = None  # folder of <image name>.png masks: SIFT ignores pixels where the mask is 0


@dataclass
class SfmReport:
    images_total: int = 0
    registered: int = 0
    models: int = 0
    points: int = 0
    mean_reprojection_error: float = float("nan")
    matcher: str = ""
    seconds: dict[str, float] = field(default_factory=dict)


def looks_like_video(names: list[str]) -> bool:
    """Frame dumps (frame_00012.png, 000123.jpg, video-0001.jpg): most names carry a frame number."""
    stems = [Path(n).stem for n in names]
    return bool(stems) and sum(bool(_VIDEO_NAME.search(s)) for s in stems) >= 0.8 * len(stems)


def choose_matcher(names: list[str], cfg: SfmConfig) -> str:
    if cfg.matcher not in MATCHERS:
        raise ConfigError(f"unknown matcher {cfg.matcher!r} (expected one of {', '.join(MATCHERS)})")
    if cfg.matcher != "auto":
        return cfg.matcher
    return "sequential" if len(names) > cfg.sequential_above or looks_like_video(names) else "exhaustive"


def check_image_folder(folder: Path) -> list[Path]:
    """Every image of the folder, each fully decoded; errors name the folder or the bad file."""
    images = list_images(Path(folder))
    require_count(len(images), Path(folder))
    for im in images:  # COLMAP keeps image names as UTF-8 text
        try:
            im.name.encode("utf-8")
        except UnicodeEncodeError:
            raise InputError(f"{folder}: image file name {im.name!r} is not valid UTF-8; rename it") from None
    check_images(images)
    return images


class _ColmapLog:
    """Route COLMAP's glog output to a file (so the terminal shows only our bars) and count lines in it."""

    def __init__(self, folder: Path):
        import pycolmap

        self.L = pycolmap.logging
        self.folder = folder
        self.saved = (self.L.alsologtostderr, self.L.stderrthreshold)
        self.L.set_log_destination(self.L.INFO, str(folder / "colmap.INFO."))
        self.L.alsologtostderr = False
        self.L.stderrthreshold = 3  # COLMAP's errors become our one-line InputError; the log keeps them

    def count(self, needle: str) -> int:
        n = 0
        for p in self.folder.glob("colmap.INFO.*"):
            try:
                n += p.read_text(errors="replace").count(needle)
            except OSError:
                pass
        return n

    def text(self) -> str:
        return "".join(p.read_text(errors="replace") for p in sorted(self.folder.glob("colmap.INFO.*")))

    def close(self) -> None:
        self.L.alsologtostderr, self.L.stderrthreshold = self.saved
        self.L.set_log_destination(self.L.INFO, "")  # the temp folder is about to go


def _run_polled(fn: Callable[[], Any], poll: Callable[[], None], every: float = 0.5) -> Any:
    """Run a blocking pycolmap call in a thread (it releases the GIL) while `poll` updates the bar."""
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["out"] = fn()
        except BaseException as e:  # re-raised in the caller's thread
            box["err"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    while t.is_alive():
        t.join(every)
        poll()
    if "err" in box:
        raise box["err"]
    return box.get("out")


def run_sfm(images_dir: Path, names: list[str], work: Path, cfg: SfmConfig, log: _ColmapLog) -> tuple[Any, SfmReport]:
    """Extraction, matching and mapping in `work`; returns the largest reconstruction and a report."""
    import pycolmap

    rep = SfmReport(images_total=len(names), matcher=choose_matcher(names, cfg))
    db = work / "database.db"
    sparse = work / "sparse"
    sparse.mkdir(parents=True, exist_ok=True)
    if cfg.camera_model not in CAMERA_MODELS:
        raise ConfigError(f"unknown camera model {cfg.camera_model!r} (expected one of {', '.join(CAMERA_MODELS)})")
    if cfg.mapper not in MAPPERS:
        raise ConfigError(f"unknown mapper {cfg.mapper!r} (expected one of {', '.join(MAPPERS)})")
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = cfg.camera_model
    if cfg.masks is not None:
        if not Path(cfg.masks).is_dir():
            raise InputError(f"{cfg.masks}: mask folder does not exist")
        reader.mask_path = str(cfg.masks)
    modes = {"auto": pycolmap.CameraMode.AUTO, "single": pycolmap.CameraMode.SINGLE, "per_image": pycolmap.CameraMode.PER_IMAGE}
    if cfg.camera_mode not in modes:
        raise ConfigError(f"unknown camera mode {cfg.camera_mode!r} (expected one of {', '.join(modes)})")
    n = len(names)
    with make_progress() as prog:
        # 1. features
        t0 = time.perf_counter()
        ex = pycolmap.FeatureExtractionOptions()
        ex.max_image_size = int(cfg.max_image_size)
        ex.sift.max_num_features = int(cfg.max_num_features)
        ex.num_threads = int(cfg.num_threads)
        task = prog.add_task("features", total=n, status=f"SIFT, max {cfg.max_image_size}px")
        _run_polled(
            lambda: pycolmap.extract_features(
                str(db), str(images_dir), image_names=names, camera_mode=modes[cfg.camera_mode], reader_options=reader,
                extraction_options=ex,
            ),
            lambda: prog.update(task, completed=min(n, log.count("Processed file"))),
        )
        prog.update(task, completed=n)
        rep.seconds["features"] = time.perf_counter() - t0

        # 2. matching
        t0 = time.perf_counter()
        mo = pycolmap.FeatureMatchingOptions()
        mo.num_threads = int(cfg.num_threads)
        if rep.matcher == "sequential":
            po = pycolmap.SequentialPairingOptions()
            po.overlap = int(cfg.sequential_overlap)
            call = lambda: pycolmap.match_sequential(str(db), matching_options=mo, pairing_options=po)  # noqa: E731
            total, needle = n, "Processing image"
        else:
            po = pycolmap.ExhaustivePairingOptions()
            nb = -(-n // int(po.block_size))
            call = lambda: pycolmap.match_exhaustive(str(db), matching_options=mo, pairing_options=po)  # noqa: E731
            total, needle = nb * nb, "Processing block"
        task = prog.add_task("matching", total=total, status=rep.matcher)
        # COLMAP logs a line as each block / image *starts*, so the finished count is one less.
        _run_polled(call, lambda: prog.update(task, completed=max(0, min(total, log.count(needle)) - 1)))
        prog.update(task, completed=total)
        rep.seconds["matching"] = time.perf_counter() - t0

        # 3. mapping
        t0 = time.perf_counter()
        task = prog.add_task("mapping", total=n, status="registered 0" if cfg.mapper == "incremental" else "global (GLOMAP)")
        count = {"n": 0}

        def on_image() -> None:
            count["n"] += 1

        if cfg.mapper == "global":  # no per-image callback: the bar shows the phase only
            gopts = pycolmap.GlobalPipelineOptions()
            models = _run_polled(lambda: pycolmap.global_mapping(str(db), str(images_dir), str(sparse), options=gopts),
                                 lambda: None)
        else:
            opts = pycolmap.IncrementalPipelineOptions()
            opts.num_threads = int(cfg.num_threads)
            models = _run_polled(
                lambda: pycolmap.incremental_mapping(str(db), str(images_dir), str(sparse), options=opts, next_image_callback=on_image),
                lambda: prog.update(task, completed=min(n, count["n"] + 2), status=f"registered {min(n, count['n'] + 2)}"),
            )
        rep.seconds["mapping"] = time.perf_counter() - t0
        rep.models = len(models or {})
        if not models:
            raise InputError(
                f"{images_dir}: structure from motion found no model (0 of {n} images registered);"
                " the photos may not overlap enough, or try --matcher exhaustive"
            )
        key, rec = max(models.items(), key=lambda kv: kv[1].num_reg_images())
        rep.registered = int(rec.num_reg_images())
        prog.update(task, completed=rep.registered, status=f"registered {rep.registered}")
    need = max(cfg.min_registered, int(round(cfg.min_registered_fraction * n + 0.4999)))
    if rep.registered < need:
        raise InputError(
            f"{images_dir}: structure from motion registered only {rep.registered} of {n} images (need {need});"
            " the photos may not overlap enough, or try --matcher exhaustive"
        )
    rep.points = int(rec.num_points3D())
    rep.mean_reprojection_error = float(rec.compute_mean_reprojection_error())
    return (rec, sparse / str(key)), rep


def prepare(
    images_dir: Path, out: Path, cfg: SfmConfig | None = None, opts: ReaderOptions | None = None, force: bool = False
) -> tuple[Scene, SfmReport]:
    """Photos -> scene folder at `out` via pycolmap SfM (kind "object" unless `opts.kind` says otherwise).

    The scene is built aside and swapped in when complete (scene.formats.output); `force` replaces an older scene."""
    import pycolmap

    cfg = cfg or SfmConfig()
    opts = opts or ReaderOptions()
    images_dir = Path(images_dir)
    opts.scene_kind("object")  # bad options fail before minutes of SfM, not after
    choose_matcher([], cfg)
    if cfg.camera_model not in CAMERA_MODELS or cfg.mapper not in MAPPERS:
        raise ConfigError(f"--camera-model must be one of {', '.join(CAMERA_MODELS)} and --mapper one of {', '.join(MAPPERS)}")
    out = Path(out)
    check_output(out, [images_dir], force)  # before minutes of SfM
    images = check_image_folder(images_dir)
    names = [p.name for p in images]
    with staged_scene(out, [images_dir], force) as stage, tempfile.TemporaryDirectory(prefix="neudon-sfm-") as tmp:
        work = Path(tmp)
        (work / "logs").mkdir()
        log = _ColmapLog(work / "logs")
        try:
            (rec, model_dir), rep = run_sfm(images_dir, names, work, cfg, log)
            model_dir.mkdir(parents=True, exist_ok=True)
            rec.write_binary(str(model_dir))
            t0 = time.perf_counter()
            undist = work / "undistorted"
            with make_progress(transient=True) as prog:
                task = prog.add_task("undistorting", total=None, status="to PINHOLE")
                _run_polled(
                    lambda: pycolmap.undistort_images(output_path=str(undist), input_path=str(model_dir), image_path=str(images_dir)),
                    lambda: None,
                )
                prog.update(task, total=1, completed=1)
            rec_u = load_reconstruction(undist / "sparse")
            src = {
                "path": str(images_dir.resolve()),
                "images_total": rep.images_total,
                "registered": rep.registered,
                "matcher": rep.matcher,
                "max_image_size": cfg.max_image_size,
                "sfm_log": "sfm.log",
            }
            reconstruction_to_scene(rec_u, undist / "images", stage, opts, "sfm", "object", src, model_dir=undist / "sparse")
            rep.seconds["undistort+write"] = time.perf_counter() - t0
        finally:
            log.close()
            txt = log.text()
            if txt:
                from ..atomic import write_text

                write_text(stage / "sfm.log", txt)
    return Scene.load(out), rep


__all__ = ["SfmConfig", "SfmReport", "prepare", "run_sfm", "check_image_folder", "choose_matcher", "looks_like_video"]
