"""`neudon bench quality`: the ablation ladder and the seed baselines on the built-in scenes, plus the N_mc sweep.

Every entry (scene, preset, N_mc) is fit -> mesh -> eval with the same shared code as `neudon demo`
(`pipeline.fit_mesh_eval`). Each finished entry is cached as OUT/results/KEY.json together with the
settings that produced it, so a crash or Ctrl-C loses at most the entry in flight (whose fit resumes from
its checkpoint); changing a setting re-runs only the entries it affects.
"""

from __future__ import annotations

import json
import shutil
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .. import runs
from ..atomic import write_json
from ..errors import ConfigError, InputError, NeudonError
from ..progress import console

LADDER = ("baseline", "n", "na", "neudonatello")
CONDITIONINGS = ("position", "position+direction")  # the scale ablation (neudonatello conditions on all three)
SEED_BASELINES = ("volsdf", "neus", "neuralangelo")
TEXTURELESS = ("geo-neus", "neuralwarp")  # RGB-only systems that target textureless surfaces (issue 17)
PRIOR_PRESETS = ("monosdf", "monosdf-zero")  # read the scenes' depth maps: shown as "uses depth priors"
INDOOR = ("manhattan",)  # ours: RGB-only, for rooms
EXTENSIONS = ("ambiguity",)  # ours: the uncertainty issue's extension, beside the faithful neudonatello
DEFAULT_PRESETS = LADDER + CONDITIONINGS + EXTENSIONS + SEED_BASELINES + TEXTURELESS + INDOOR + PRIOR_PRESETS
DEFAULT_NMC = (3, 5, 10, 20)
SCENE_KINDS = ("object", "room", "icl")  # icl: ../shared/data/icl_livingroom1, scored against its point reference
SEEDED = ("baseline", "neudonatello", "manhattan")  # the presets `--seeds K` repeats
MD_SECTION = "bench-quality"


@dataclass
class QualityBenchConfig:
    scenes: tuple[str, ...] = SCENE_KINDS
    presets: tuple[str, ...] = DEFAULT_PRESETS
    nmc: tuple[int, ...] = DEFAULT_NMC  # swept on `neudonatello`; empty: no sweep
    iters: int | None = None  # None: the profile's default
    profile: str = "cpu"
    res: int = 512
    views: int | None = None
    size: int | None = None
    seed: int = 0
    seeds: int = 1  # training seeds of `baseline` and `neudonatello` (0 .. seeds-1; the other presets: seed 0)
    realism: str = "realistic"  # the built-in scenes' photo effects: realistic | clean (synthetic.render)
    data: Path = Path("../shared/data")  # where icl_livingroom1 lies
    out: Path = Path("bench-quality")
    device: str | None = None
    overrides: list[str] = field(default_factory=list)
    cached_only: bool = False  # tables from the finished entries in OUT/results; run nothing

    def validate(self) -> None:
        from ..presets import PRESETS

        for s in self.scenes:
            if s not in SCENE_KINDS:
                raise ConfigError(f"--scenes: unknown scene {s!r} (expected {', '.join(SCENE_KINDS)})")
        for p in self.presets:
            if p not in PRESETS:
                raise ConfigError(f"--presets: unknown preset {p!r} (expected one of {', '.join(PRESETS)})")
        for k in self.nmc:
            if k < 2:
                raise ConfigError(f"--nmc: every N_mc must be at least 2, got {k}")
        if not self.scenes or (not self.presets and not self.nmc):
            raise ConfigError("nothing to run: give at least one scene and one preset or N_mc value")
        if self.res < 16:
            raise ConfigError(f"--res must be at least 16, got {self.res}")
        if self.seeds < 1:
            raise ConfigError(f"--seeds must be at least 1, got {self.seeds}")
        from ..synthetic.render import REALISM

        if self.realism not in REALISM:
            raise ConfigError(f"--realism must be one of {', '.join(REALISM)}, got {self.realism!r}")


@dataclass(frozen=True)
class Entry:
    key: str
    scene: str
    preset: str
    n_mc: int | None  # None: the preset's own value
    group: str  # "ladder" | "baseline" | "nmc" | "seed"
    train_seed: int = 0


def plan(cfg: QualityBenchConfig) -> list[Entry]:
    """All entries, each once (the sweep's N_mc equal to the default is the `neudonatello` entry itself)."""
    from ..method.config import resolve_config

    default_nmc = resolve_config("neudonatello", cfg.profile).render.n_mc
    out: dict[str, Entry] = {}
    for s in cfg.scenes:
        for p in cfg.presets:
            group = "ladder" if p in LADDER else "baseline" if p in SEED_BASELINES else "other"
            out.setdefault(f"{s}-{p}", Entry(f"{s}-{p}", s, p, None, group))
        for k in cfg.nmc:
            key = f"{s}-neudonatello" if k == default_nmc else f"{s}-neudonatello-nmc{k}"
            out.setdefault(key, Entry(key, s, "neudonatello", None if k == default_nmc else k, "nmc" if k != default_nmc else "ladder"))
        for p in SEEDED:
            if p in cfg.presets:
                for k in range(1, cfg.seeds):
                    out.setdefault(f"{s}-{p}-seed{k}", Entry(f"{s}-{p}-seed{k}", s, p, None, "seed", k))
    return list(out.values())


def entry_config(cfg: QualityBenchConfig, e: Entry):
    from ..method.config import resolve_config

    ov = list(cfg.overrides) + ([f"render.n_mc={e.n_mc}"] if e.n_mc is not None else [])
    ov += [f"train.seed={e.train_seed}"] if e.train_seed else []
    return resolve_config(e.preset, cfg.profile, cfg.iters, ov)


def _signature(cfg: QualityBenchConfig, tcfg) -> dict[str, Any]:
    return {"train_config": tcfg.to_dict(), "res": cfg.res, "views": cfg.views, "size": cfg.size, "seed": cfg.seed,
            "realism": cfg.realism}


def _scene_dir(cfg: QualityBenchConfig, kind: str) -> Path:
    from ..scene.model import SCENE_FILE
    from ..synthetic.scenes import generate_scene

    if kind == "icl":
        return _icl_scene(cfg)
    d = Path(cfg.out) / "scenes" / (kind if cfg.realism == "clean" else f"{kind}-{cfg.realism}")
    marker = d / "bench-scene.json"
    want = {"kind": kind, "views": cfg.views, "size": cfg.size, "seed": cfg.seed, "realism": cfg.realism}
    if (d / SCENE_FILE).is_file() and marker.is_file() and json.loads(marker.read_text()) == want:
        return d
    console.print(f"generating the synthetic {kind} scene ({cfg.realism}) in {d}")
    generate_scene(d, kind, n_views=cfg.views, width=cfg.size, height=cfg.size, seed=cfg.seed, realism=cfg.realism)
    write_json(marker, want)
    return d


def _icl_scene(cfg: QualityBenchConfig) -> Path:
    """icl_livingroom1 through `prepare` (as bench real does), its reference_points.ply as the GT."""
    from ..scene.model import Scene
    from .real import capture, prepare_capture

    c = capture("icl_livingroom1")
    src = Path(cfg.data) / c.folder
    ref = src / "reference_points.ply"
    if not ref.is_file():
        raise ConfigError(f"{ref}: not found (icl_livingroom1 needs its reference point cloud; --data DIR)")
    scene_dir, _ = prepare_capture(c, Path(cfg.data), Path(cfg.out))
    scene = Scene.load(scene_dir, check_files=False)
    if scene.gt_mesh != str(ref.resolve()):
        scene.gt_mesh = str(ref.resolve())
        scene.save()
    return scene_dir


WORLD_THRESHOLDS = {"2cm": 0.02, "5cm": 0.05}  # metres (icl_livingroom1)


def world_thresholds(scene: str, scene_dir: Path) -> dict[str, float]:
    """Thresholds in world units, converted to the normalised units the evaluation works in (icl only)."""
    if scene != "icl":
        return {}
    from ..scene.model import Scene

    sc = Scene.load(scene_dir, check_files=False).normalization.scale
    return {k: v * sc for k, v in WORLD_THRESHOLDS.items()}


def _rescore_world(cfg: QualityBenchConfig, e: Entry, doc: dict[str, Any], scene_dir: Path, cache: Path) -> dict[str, Any]:
    """Entries cached before the world-unit thresholds existed: evaluate their mesh again at those (the
    mesh is on disk; seconds, not a refit)."""
    world = world_thresholds(e.scene, scene_dir)
    run_dir = Path(cfg.out) / "runs" / e.key
    if not world or all(f"f1@{k}" in doc["metrics"] for k in world) or not (run_dir / runs.MESH).is_file():
        return doc
    from ..evaluate.run_folder import evaluate_run

    ev = evaluate_run(run_dir, thresholds=list(world.values()), uncertainty=False)
    at = {round(a.threshold, 9): a for a in ev.metrics.at}
    for k, t in world.items():
        a = at[round(t, 9)]
        for m in ("precision", "recall", "f1"):
            doc["metrics"][f"{m}@{k}"] = float(getattr(a, m))
    doc.pop("cached", None)
    write_json(cache, doc)
    doc["cached"] = True
    return doc


def _read_result(path: Path) -> dict[str, Any] | None:
    """A cached entry, or None when it cannot be read (a broken cache entry only means a refit)."""
    from ..jsonfile import read_json

    try:
        return read_json(path, "bench result")
    except InputError:
        return None


def _unnamed(sig: dict[str, Any]) -> dict[str, Any]:
    """A signature without the preset's name: two names of one config train the same."""
    tc = {k: v for k, v in (sig.get("train_config") or {}).items() if k != "preset"}
    return {**sig, "train_config": tc}


def cached_entry(cfg: QualityBenchConfig, e: Entry) -> dict[str, Any] | None:
    """The finished entry from OUT/results when it was made with exactly these settings, else None.

    A preset that resolves to the same training config as a finished entry of the same scene (`position`
    is `na`'s config) reuses that fit, marked `same_as`: fitting it again would only measure seed noise.
    """
    from .signature import same_signature

    results = Path(cfg.out) / "results"
    sig = _signature(cfg, entry_config(cfg, e))
    own = results / f"{e.key}.json"
    doc = _read_result(own) if own.is_file() else None
    if doc is not None and same_signature(doc.get("signature"), sig, "train_config"):
        doc["cached"] = True
        return doc
    for other in sorted(results.glob(f"{e.scene}-*.json")) if results.is_dir() else []:
        if other == own:
            continue
        doc = _read_result(other)
        if doc and doc.get("scene") == e.scene and "metrics" in doc and isinstance(doc.get("signature"), dict) and \
                same_signature(_unnamed(doc["signature"]), _unnamed(sig), "train_config"):
            return {**doc, "key": e.key, "preset": e.preset, "group": e.group, "same_as": doc.get("key"),
                    "cached": True}
    return None


def _as_run_saves_it(tcfg, scene_dir: Path) -> dict[str, Any]:
    """The entry's config as `fit` writes it into config.json (its `auto` choices settled for the scene): an
    unresolved config never equals a saved one, and a finished fit would be refitted."""
    from ..method.config import Config
    from ..scene.model import Scene
    from ..train.trainer import resolve_for_scene

    resolved = Config.from_dict(tcfg.to_dict())
    resolve_for_scene(resolved, Scene.load(scene_dir))
    return resolved.to_dict()


def run_entry(cfg: QualityBenchConfig, e: Entry, scene_dir: Path) -> dict[str, Any]:
    """One entry, from its cache when the settings match; otherwise fit (resuming) -> mesh -> eval."""
    from ..pipeline import fit_mesh_eval

    out = Path(cfg.out)
    tcfg = entry_config(cfg, e)
    sig = _signature(cfg, tcfg)
    cache = out / "results" / f"{e.key}.json"
    doc = cached_entry(cfg, e)
    if doc is not None:
        return _rescore_world(cfg, e, doc, scene_dir, cache)
    run_dir = out / "runs" / e.key
    if (run_dir / runs.CONFIG).is_file():
        try:
            same = json.loads((run_dir / runs.CONFIG).read_text()) == _as_run_saves_it(tcfg, scene_dir)
        except json.JSONDecodeError:
            same = False
        if not same or (run_dir / "bench-signature.json").is_file() and json.loads((run_dir / "bench-signature.json").read_text()) != sig:
            console.print(f"{run_dir}: a run of other settings (its config differs from this entry's); "
                          "removed, the entry trains from the start", highlight=False)
            shutil.rmtree(run_dir)  # a stale run of other settings: its checkpoint cannot be resumed
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "bench-signature.json", sig)
    from ..pipeline import THRESHOLDS
    from ..method.config import used_priors

    world = world_thresholds(e.scene, scene_dir)
    r = fit_mesh_eval(scene_dir, run_dir, tcfg, res=cfg.res, device=cfg.device,
                      thresholds=(*THRESHOLDS, *world.values()))
    for name, t in world.items():  # the capture is in metres: F1 at 2 and 5 cm, as the indoor issue asks
        for k in ("precision", "recall", "f1"):
            r.metrics[f"{k}@{name}"] = r.metrics.pop(f"{k}@{t:g}", None)
    doc = {"key": e.key, "scene": e.scene, "preset": e.preset, "n_mc": tcfg.render.n_mc if tcfg.model.uncertainty else None,
           "group": e.group, "metrics": r.metrics, "timings_s": r.timings, "fit": r.fit, "signature": sig}
    if used_priors(tcfg):
        doc["priors"] = list(used_priors(tcfg))
    write_json(cache, doc)
    doc["cached"] = False
    return doc


def run_quality_bench(cfg: QualityBenchConfig, command: str = "neudon bench quality") -> dict[str, Any]:
    """Run (or resume) every planned entry; -> the report dict (also written as OUT/quality.json)."""
    from ..report.machine import machine_info

    cfg.validate()
    entries = plan(cfg)
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    scenes: dict[str, Path] = {}
    for i, e in enumerate(entries):
        if cfg.cached_only:
            doc = cached_entry(cfg, e)
            results.append(doc if doc is not None else {"key": e.key, "scene": e.scene, "preset": e.preset,
                                                         "n_mc": entry_config(cfg, e).render.n_mc,
                                                         "group": e.group, "missing": True})
            continue
        console.rule(f"[bold][{i + 1}/{len(entries)}] {e.key}")
        try:
            if e.scene not in scenes:
                scenes[e.scene] = _scene_dir(cfg, e.scene)
            results.append(run_entry(cfg, e, scenes[e.scene]))
        except KeyboardInterrupt:
            raise
        except NeudonError as err:
            console.print(f"[red]{e.key} failed: {err}[/]")
            results.append({"key": e.key, "scene": e.scene, "preset": e.preset, "group": e.group, "error": str(err)})
        except Exception as err:  # one broken entry must not lose an hour of others
            console.print(f"[red]{e.key} failed: {type(err).__name__}: {err}[/]")
            results.append({"key": e.key, "scene": e.scene, "preset": e.preset, "group": e.group,
                            "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()[-2000:]})
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items() if k not in ("out",)}
    settings["iters_effective"] = entry_config(cfg, entries[0]).train.iters
    report = {"bench": "quality", "date": time.strftime("%Y-%m-%d"), "command": command, "machine": machine_info(cfg.device),
              "settings": settings, "wall_s": time.perf_counter() - t0, "entries": results,
              "comparison": ladder_comparison(results)}
    write_json(Path(cfg.out) / "quality.json", report)
    return report


def seed_groups(results: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """(scene, preset) -> the finished entries of every training seed of that preset (N_mc sweep excluded)."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in results:
        if "metrics" in r and r.get("group") != "nmc":
            out.setdefault((r["scene"], r["preset"]), []).append(r)
    return out


def mean_spread(vals: list[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (None with fewer than two values) of the values that exist."""
    v = [float(x) for x in vals if x is not None]
    if not v:
        return None, None
    m = sum(v) / len(v)
    return m, (None if len(v) < 2 else (sum((x - m) ** 2 for x in v) / (len(v) - 1)) ** 0.5)


def ladder_comparison(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per scene: F1 / Chamfer of `neudonatello` minus `baseline`, means over their seeds (positive F1 =
    the paper's direction), with each side's spread and seed count."""
    groups = seed_groups(results)
    out = []
    for scene in sorted({r["scene"] for r in results}):
        b, n = groups.get((scene, "baseline")), groups.get((scene, "neudonatello"))
        if b and n:
            row: dict[str, Any] = {"scene": scene, "seeds": {"baseline": len(b), "neudonatello": len(n)}}
            for k in ("f1@0.01", "f1@0.005", "chamfer"):
                bm, bs = mean_spread([r["metrics"].get(k) for r in b])
                nm, ns = mean_spread([r["metrics"].get(k) for r in n])
                row[k] = {"baseline": bm, "neudonatello": nm, "delta": None if bm is None or nm is None else nm - bm,
                          "baseline_std": bs, "neudonatello_std": ns}
            out.append(row)
    return out


# ---- tables -------------------------------------------------------------------------------------------

COLUMNS = (("accuracy", "Acc", 4), ("completeness", "Comp", 4), ("chamfer", "Chamfer", 4), ("precision@0.01", "P@0.01", 3),
           ("recall@0.01", "R@0.01", 3), ("f1@0.01", "F1@0.01", 3), ("precision@0.005", "P@0.005", 3),
           ("recall@0.005", "R@0.005", 3), ("f1@0.005", "F1@0.005", 3), ("ause", "AUSE", 3), ("ause_random", "AUSE rnd", 3),
           ("psnr", "PSNR", 2), ("f1@2cm", "F1@2cm (icl)", 3), ("f1@5cm", "F1@5cm (icl)", 3))


def _preset_label(r: dict[str, Any]) -> str:
    """A preset that read depth maps is never shown as if it were RGB-only; a reused fit says whose it is."""
    pri = r.get("priors") or []
    same = r.get("same_as")
    same_preset = same[len(r["scene"]) + 1:] if isinstance(same, str) and same.startswith(f"{r['scene']}-") else same
    return (r["preset"] + (f" (uses {' and '.join(pri)} priors)" if pri else "")
            + (f" (= {same_preset}: the same config)" if same else ""))


def _speed(r: dict[str, Any]) -> str:
    """Training seconds per iteration (comparable also for an entry whose fit was resumed part-way)."""
    v = (r.get("fit") or {}).get("s_per_it")
    return "—" if v is None else f"{v:.2f}"


def table_rows(report: dict[str, Any]) -> tuple[list[str], list[list[str]], list[str], list[list[str]]]:
    """(headers, rows) of the main table and of the N_mc sweep, as strings."""
    from ..report.markdown import fmt

    heads = ["scene", "preset", *[c[1] for c in COLUMNS], "s/it"]
    main, sweep = [], []
    for r in report["entries"]:
        m = r.get("metrics")
        if m is None:
            why = "not run" if r.get("missing") else f"failed: {r.get('error', '')[:60]}"
            row = [r["scene"], r["preset"], *["—"] * len(COLUMNS), why]
        else:
            row = [r["scene"], _preset_label(r), *[fmt(m.get(k), d) for k, _, d in COLUMNS], _speed(r)]
        if r.get("group") not in ("nmc", "seed"):
            main.append(row)
        if r.get("preset") == "neudonatello" and (r.get("group") == "nmc" or r.get("n_mc") in report["settings"]["nmc"]):
            nmc = r.get("n_mc") if r.get("n_mc") is not None else "?"
            sweep.append([r["scene"], str(nmc), *row[2:]])
    sweep.sort(key=lambda x: (x[0], int(x[1]) if x[1].isdigit() else 0))
    return heads, main, ["scene", "N_mc", *heads[2:]], sweep


SEED_COLUMNS = (("f1@0.01", "F1@0.01", 3), ("f1@0.005", "F1@0.005", 3), ("chamfer", "Chamfer", 4), ("ause", "AUSE", 3),
                ("ause_random", "AUSE rnd", 3), ("psnr", "PSNR", 2))


def seed_rows(report: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Mean ± spread over training seeds for the presets with more than one finished seed."""
    from ..report.markdown import fmt

    heads = ["scene", "preset", "seeds", *[c[1] for c in SEED_COLUMNS]]
    rows = []
    for (scene, preset), rs in seed_groups(report["entries"]).items():
        if len(rs) < 2:
            continue
        cells = []
        for k, _, d in SEED_COLUMNS:
            m, sd = mean_spread([r["metrics"].get(k) for r in rs])
            cells.append("—" if m is None else f"{fmt(m, d)} ± {fmt(sd, d)}")
        rows.append([scene, preset, str(len(rs)), *cells])
    return heads, rows


def rich_tables(report: dict[str, Any]):
    from ..report.tables import result_table

    heads, main, sheads, sweep = table_rows(report)
    seed_h, seed_r = seed_rows(report)
    out = []
    for title, h, rows in ((f"neudon bench quality ({report['settings']['profile']} profile, {report['settings']['iters_effective']} iters)", heads, main),
                           ("N_mc sweep (neudonatello)", sheads, sweep), ("training seeds (mean ± spread)", seed_h, seed_r)):
        if not rows:
            continue
        out.append(result_table(title, h, rows, left=2))
    return out


def markdown_section(report: dict[str, Any], label: str = "") -> str:
    from ..report.machine import machine_line
    from ..report.markdown import fmt, md_table

    heads, main, sheads, sweep = table_rows(report)
    s = report["settings"]
    lines = [f"## Quality: ablation ladder and seed baselines (`neudon bench quality`){label}", "",
             f"- Date: {report['date']}; machine: {machine_line(report['machine'])}.",
             f"- Command: `{report['command']}`",
             f"- Settings: `{s['profile']}` profile, {s['iters_effective']} iterations per entry, mesh res {s['res']}, "
             f"scenes {', '.join(s['scenes'])} (built-in ones {s.get('realism', 'clean')}; icl: its point reference, "
             "precision only where it has points); distances in normalised units; "
             + ("tables rebuilt from the finished entries cached in OUT/results (`--cached`; `s/it`: each entry's own training speed)."
                if s.get("cached_only") else f"wall time {report['wall_s'] / 60:.1f} min."),
             "- Acc / Comp / Chamfer: mean distances (lower is better); P / R / F1 at the threshold (higher is better); "
             "AUSE: area between the uncertainty and oracle sparsification curves (lower is better; — when the preset has no uncertainty); AUSE rnd: the same for a random order (an uncertainty that ranks the error at all is below it).",
             "", md_table(heads, main, 2)]
    if sweep:
        lines += ["", "N_mc sweep (`neudonatello`, Monte Carlo draws per sample point):", "", md_table(sheads, sweep, 2)]
    seed_h, seed_r = seed_rows(report)
    if seed_r:
        lines += ["", "Training seeds (mean ± sample standard deviation):", "", md_table(seed_h, seed_r, 3)]
    comp = report.get("comparison") or []
    if comp:
        lines += ["", "`neudonatello` vs `baseline` (paper, ScanNet++: F1 0.591 -> 0.621):", ""]
        rows = []
        for c in comp:
            f = c["f1@0.01"]
            f5 = c["f1@0.005"]
            rows.append([c["scene"], fmt(f["baseline"], 3), fmt(f["neudonatello"], 3), fmt(f["delta"], 3),
                         fmt(f5["baseline"], 3), fmt(f5["neudonatello"], 3), fmt(f5["delta"], 3)])
        lines.append(md_table(["scene", "F1@0.01 baseline", "F1@0.01 neudonatello", "Δ", "F1@0.005 baseline", "F1@0.005 neudonatello", "Δ"], rows, 1))
    return "\n".join(lines) + "\n"
