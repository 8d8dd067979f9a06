"""`neudon eval`: geometry metrics with the published protocols; `neudon bench eval`: their cost."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Literal, List, Optional

import typer


from neudon_core import runs
from neudon_core.errors import InputError
from neudon_core.progress import console, results


class Protocol(str, Enum):
    standard = "standard"
    tnt = "tnt"
    scannetpp = "scannetpp"


class Frame(str, Enum):
    normalized = "normalized"
    world = "world"


HELP = """Evaluate a reconstruction against ground truth.

TARGET is a run folder (RUN/mesh.ply against the scene's gt_mesh, in the scene's normalised frame, F1 at 0.01 and 0.005, output in RUN/eval/) or a mesh / point-cloud file (needs --gt in the same frame; default threshold 1% of the GT bounding-box diagonal; output in MESH_eval/).

--views: the run's held-out photos instead of geometry (no ground truth needed): PSNR, SSIM, in the masks, on the surface's pixels and on the rest, and after a per-image exposure fit; a table, RUN/eval/views.json and a photo | render | error | normals picture, views.png.

--protocol tnt: the official Tanks and Temples procedure on --scene-dir DIR --scene NAME (per-scene tau). --protocol scannetpp: culled to what the scene's cameras see, threshold 0.025. --uncertainty: sparsification of the mesh's sdf_variance against its GT error (AUSE).
"""

def _eval_views(run_dir: Path, out: Path, n_views: int) -> None:
    from neudon_core.report.heldout_views import evaluate_views
    from neudon_core.progress import make_progress
    from rich.table import Table

    bar = make_progress()
    with bar:
        task = bar.add_task("held-out views", total=None, status="")
        res = evaluate_views(run_dir, out, n_views, on_view=lambda k, n: bar.update(task, completed=k, total=n))
    fmt = lambda v, d=2: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    t = Table(title=f"neudon eval --views ({res['size'][0]}x{res['size'][1]}, step {res['step']})")
    for col in ("view", "PSNR", "SSIM", "mask", "surf %", "surf", "rest", "right", "+exp"):
        t.add_column(col, justify="left" if col == "view" else "right", no_wrap=col != "view")
    for r in res["views"] + [dict(res["mean"], name="mean")]:
        t.add_row(r["name"], fmt(r["psnr"]), fmt(r["ssim"], 3), fmt(r["psnr_mask"]), f"{100 * r['surface_share']:.0f}",
                  fmt(r["psnr_surface"]), fmt(r["psnr_rest"]), fmt(r["psnr_right"]), fmt(r["psnr_right_exposure"]))
    results.print(t)
    console.print("PSNR in dB. mask: inside the scene's masks; surf %, surf: the pixels the SDF covers (opacity > 0.5) "
                  "and their PSNR; rest: the other pixels (the background model, or nothing); right: the right half "
                  "(in the masks, where there are masks); +exp: the same after a gain and offset per channel fitted "
                  "on the left half (NeRF-W's protocol): what the camera's exposure changes cost.", highlight=False)
    console.print(f"written: {out / 'views.json'}, {res['picture']}", highlight=False, soft_wrap=True)


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("eval", help=HELP)
    def eval_cmd(
        target: Path = typer.Argument(..., help="Run folder, or a mesh / point cloud file."),
        gt: Optional[Path] = typer.Option(None, "--gt", show_default="a run's scene gt_mesh", help="Ground-truth mesh or point cloud (same frame as the mesh)."),
        threshold: Optional[List[float]] = typer.Option(None, "--threshold", "-t", show_default='runs 0.01 and 0.005 normalised; mesh files 1% of the GT diagonal', help="Distance threshold; repeat for several (the first is the primary one)."),
        protocol: Protocol = typer.Option(Protocol.standard, "--protocol", help="standard | tnt | scannetpp"),
        scene_dir: Optional[Path] = typer.Option(None, "--scene-dir", show_default='none', help="T&T: folder with NAME.ply, NAME.json, NAME_trans.txt, NAME_COLMAP_SfM.log."),
        scene: Optional[str] = typer.Option(None, "--scene", show_default='none', help="T&T scene name (Barn, Caterpillar, ...)."),
        traj: Optional[Path] = typer.Option(None, "--traj", show_default="the run's own", help="T&T: the reconstruction's camera .log (found in the scene / run for runs)."),
        tnt_icp: Literal["toolbox", "intended"] = typer.Option("toolbox", "--tnt-icp", help="T&T ICP criteria: toolbox (as the official toolbox runs, the published numbers) | intended (tighter, unsafe on partial reconstructions)."),
        cameras: Optional[Path] = typer.Option(None, "--cameras", show_default='none', help="ScanNet++ with a mesh file: the neudon scene whose cameras cull."),
        frame: Frame = typer.Option(Frame.normalized, "--frame", help="Runs: evaluate in the scene's normalised frame or in world units."),
        uncertainty: bool = typer.Option(False, "--uncertainty", help="Add the sparsification analysis (needs sdf_variance in the mesh)."),
        mesh: Optional[Path] = typer.Option(None, "--mesh", show_default='RUN/mesh.ply', help="Runs: evaluate this mesh instead of RUN/mesh.ply."),
        n_points: Optional[int] = typer.Option(None, "--n-points", show_default="200000; T&T: the mesh vertices", help="Points sampled per mesh."),
        density: Optional[float] = typer.Option(None, "--density", show_default='none: --n-points', help="Sample this many points per unit area instead of --n-points."),
        seed: int = typer.Option(0, "--seed", help="Sampling seed."),
        out: Optional[Path] = typer.Option(None, "-o", "--output", "--out", show_default='RUN/eval, or MESH_eval beside a mesh file', help="Output folder."),
        allow_non_manifold: bool = typer.Option(False, "--allow-non-manifold", help="Evaluate a non-manifold mesh (warning only)."),
        no_ply: bool = typer.Option(False, "--no-ply", help="Skip the error-coloured PLYs."),
        force: bool = typer.Option(False, "--force", help="Overwrite report files in -o that neudon eval did not write."),
        views: bool = typer.Option(False, "--views", help="Runs: score the held-out photos (image error by region, exposure) instead of geometry."),
        n_views: int = typer.Option(0, "--n-views", show_default="all held-out views", help="With --views: this many, spread over the held-out views."),
    ) -> None:
        from neudon_core.evaluate import report
        from neudon_core.evaluate.run_folder import Evaluation, evaluate_mesh_pair, evaluate_run, tnt_log_for_run
        from neudon_core.evaluate.surfaces import check_surface, load_surface

        if n_points is not None and not 0 < n_points <= 50_000_000:
            raise InputError(f"--n-points: must be in 1..50,000,000, got {n_points}")
        thresholds = list(threshold or [])
        if out is not None:
            report.check_report_dir(out, force)  # before minutes of evaluation
        is_run = target.is_dir()
        if views:
            if not is_run:
                raise InputError(f"{target}: --views needs a run folder (it renders the run's held-out views)")
            runs.check_run(target)
            _eval_views(target, out or target / runs.EVAL, n_views)
            return
        if is_run:
            runs.check_run(target, need_checkpoint=False)
        elif not target.exists():
            raise InputError(f"{target}: no such run folder or mesh file")

        if protocol is Protocol.tnt:
            from neudon_core.evaluate.tnt import TntConfig, evaluate_tnt

            if tnt_icp not in ("toolbox", "intended"):
                raise InputError(f"--tnt-icp must be toolbox or intended, got {tnt_icp!r}")
            tcfg = (TntConfig.toolbox_effective if tnt_icp == "toolbox" else TntConfig.intended)(seed=seed)

            if scene_dir is None or scene is None:
                raise InputError("--protocol tnt needs --scene-dir DIR and --scene NAME")
            mesh_path = mesh or (target / runs.MESH if is_run else target)
            if traj is None:
                if not is_run:
                    raise InputError(f"{target}: --protocol tnt on a mesh file needs --traj (its camera .log)")
                traj = tnt_log_for_run(target, scene)
            recon = check_surface(load_surface(mesh_path, "reconstruction"), "reconstruction", allow_non_manifold)
            m = evaluate_tnt(recon, traj, scene_dir, scene, tau=thresholds[0] if thresholds else None, n_points=n_points, density=density, seed=seed, cfg=tcfg)
            ev = Evaluation(m, None, target / runs.EVAL if is_run else None)
        elif is_run:
            ev = evaluate_run(
                target, frame.value, thresholds or None, protocol.value, mesh, gt, n_points, density, seed, uncertainty, allow_non_manifold
            )
        else:
            if gt is None:
                raise InputError(f"{target}: evaluating a mesh file needs --gt GT")
            pred = check_surface(load_surface(target, "mesh"), "mesh", allow_non_manifold)
            gts = check_surface(load_surface(gt, "ground truth"), "ground truth")
            if protocol is Protocol.scannetpp:
                from neudon_core.evaluate.scannetpp import ScannetppConfig, evaluate_scannetpp
                from neudon_core.evaluate.sparsification import sparsification
                from neudon_core.evaluate.run_folder import variance_of
                from neudon_core.scene.model import Scene

                if cameras is None:
                    raise InputError("--protocol scannetpp on a mesh file needs --cameras SCENE (its scene.json)")
                sc = Scene.load(cameras, check_files=False)
                cfg = ScannetppConfig(n_points=n_points or ScannetppConfig.n_points)
                if thresholds:
                    cfg.threshold = thresholds[0]
                m = evaluate_scannetpp(pred, gts, [f.camera for f in sc.frames], cfg, seed, thresholds[1:])
                ev = Evaluation(m, sparsification(pred.vertices, variance_of(pred), gts, seed=seed) if uncertainty else None)
            else:
                if not thresholds:
                    thresholds = [0.01 * gts.bbox_diagonal()]
                    console.print(f"threshold: {thresholds[0]:.4g} (1% of the GT bounding-box diagonal; set it with --threshold)")
                ev = evaluate_mesh_pair(pred, gts, thresholds, n_points, density, seed, uncertainty)
            ev.metrics.info.setdefault("protocol", protocol.value)
        out_dir = out or ev.out_dir or target.with_name(target.stem + "_eval")
        written = report.write_report(ev.metrics, out_dir, ev.sparsification, plys=not no_ply)
        title = f"neudon eval - {protocol.value}"
        if "frame" in ev.metrics.info:
            title += f" ({ev.metrics.info['frame']} frame)"
        results.print(report.metrics_table(ev.metrics, title))
        if protocol is Protocol.tnt:
            console.print(f"alignment: scale {ev.metrics.info['scale']:.5g}, trajectory inliers {ev.metrics.info['trajectory_inliers']:.0%}")
        if ev.sparsification is not None:
            results.print(report.sparsification_table(ev.sparsification))
        console.print(f"written: {', '.join(str(p) for p in written.values())}", highlight=False, soft_wrap=True)

    @bench.command("eval", help="Cost of the metrics: open3d KD-tree vs scipy cKDTree nearest neighbours, by point count.")
    def bench_eval(
        sizes: List[int] = typer.Option([20_000, 100_000, 400_000], "--size", help="Points per side; repeat."),
        repeats: int = typer.Option(3, "--repeats"),
        out: Path = typer.Option(Path("bench-eval.json"), "-o", "--output", "--out"),
    ) -> None:
        from neudon_core.evaluate.bench import bench_table, run_bench

        rows = run_bench(sizes, repeats, out)
        results.print(bench_table(rows))
        console.print(f"written: {out}")
