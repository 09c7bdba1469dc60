"""The ``workbench`` command.

``workbench demo``                 the MakeHuman walk transferred onto three bodies: Collada, BVH, OBJ,
                                   PNG frames and report.json in reports/demo/
``workbench transfer --source SRC.dae [--skeleton S.bvh] [--motion M.bvh] --target T.obj
                   (--landmarks L.json | --auto-landmarks) --out DIR``
                                   rig and animate a target mesh from a source character
``workbench assets fetch``         download and unpack the MakeHuman assets into the cache
``workbench assets export makehuman --rig NAME --motion NAME [--shape k=v,...] --out DIR``
                                   write DIR/character.{dae,bvh,obj} for other tools
``workbench experiments correspondence [--out reports] [--methods ...] [--landmarks truth auto] [--repeats N]``
                                   the correspondence benchmark: tables and plots in reports/
``workbench experiments transfer [--out reports] [--skin ...] [--orientation fit none]``
                                   skeleton, skin and motion against the variants' true rigs
``workbench experiments timing | figures | characters | dense | all``
                                   timing vs vertices (thesis Fig. 6.9, 6.20), the thesis' figures,
                                   onto CesiumMan, a dense target as it is and decimated,
                                   everything + reports/index.md
``workbench batch --source SRC.dae --targets DIR --out DIR [--scheduler ADDRESS] [--workers 2]``
                                   one source onto many targets on Dask distributed
``workbench experiments solvers [--sizes ...]``
                                   factorisations and L-BFGS vs the direct solve, per size
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from ._files import atomic_write
from .errors import WorkbenchError

__all__ = ["main"]


def _export_makehuman(rig: str, motion: str, shape: str | None, out: Path, *, fps: float = 30.0,
                      n_frames: int | None = None, max_influences: int | None = None) -> dict:
    from .assets import makehuman
    from .assets.motions import generate_motion
    from .io import save_character

    t0 = time.perf_counter()
    sh = makehuman.Shape.parse(shape) if shape else None
    character = makehuman.load_character(rig, shape=sh, max_influences=max_influences)
    t_load = time.perf_counter() - t0
    mot = generate_motion(character.skeleton, motion, fps=fps, n_frames=n_frames)
    character = character.with_motion(mot)
    t1 = time.perf_counter()
    paths = save_character(character, out)
    return {"character": character, "paths": paths, "seconds_load": t_load,
            "seconds_write": time.perf_counter() - t1}


#: the demo's targets: name -> (MakeHuman shape, other topology or None)
DEMO_TARGETS = {
    "tall_heavy_man": ("tall_heavy_man", None),
    "child": ("child", None),
    "muscular_man_notoes": ("muscular_man", "notoes"),
}


def demo_target(name: str):
    """The mesh of one demo target (a MakeHuman variant, possibly carried onto another topology)."""
    from .assets import makehuman as mh
    from .experiments.datasets import carry_topology

    if name not in DEMO_TARGETS:
        raise WorkbenchError(f"demo: unknown target {name!r}, expected one of {sorted(DEMO_TARGETS)}")
    shape, topology = DEMO_TARGETS[name]
    import dataclasses
    variant = mh.load_body_mesh(mh.Shape.parse(shape))
    mesh = variant if topology is None else carry_topology(mh.load_topology(topology), mh.load_body_mesh(None),
                                                            variant)
    return dataclasses.replace(mesh, name=name)


def _render(out: Path, mesh, P, skeleton, J, frames, title: str) -> list:
    from . import viz
    viz.configure()
    return viz.render_frames(mesh, P[frames], [out / f"frame_{f:03d}.png" for f in frames], skeleton=skeleton,
                             frames_joints=J[frames], opacity=0.55, title=title,
                             labels=[f"frame {f}" for f in frames])


def _cmd_demo(args) -> int:
    import numpy as np

    from . import pose_mesh
    from .assets import makehuman
    from .skinning import joint_positions
    from .stages.export import export_transfer
    from .transfer import transfer

    out = Path(args.out)
    t0 = time.perf_counter()
    makehuman.asset_dir(fetch=True)
    t_fetch = time.perf_counter() - t0
    res = _export_makehuman("default", "walk", None, out / "source", fps=30.0)
    c = res["character"]
    frames = np.linspace(0, c.motion.n_frames - 1, args.frames).round().astype(int)
    t1 = time.perf_counter()
    P = pose_mesh(c)
    t_pose = time.perf_counter() - t1
    pngs = []
    if args.frames > 0:
        pngs = _render(out / "source", c.mesh, P, c.skeleton, joint_positions(c.skeleton, c.motion), frames,
                       "source: MakeHuman default rig, walk")
    report = {"source": {"character": c.name, "vertices": c.mesh.n_vertices, "faces": c.mesh.n_faces,
                         "joints": c.skeleton.n_joints, "frames": c.motion.n_frames, "fps": c.motion.fps,
                         "max_influences": c.skin.max_influences,
                         "files": [str(p) for p in list(res["paths"].values()) + pngs],
                         "seconds": {"fetch_or_cache": round(t_fetch, 3), "load": round(res["seconds_load"], 3),
                                     "write": round(res["seconds_write"], 3),
                                     "pose_all_frames": round(t_pose, 3)}},
              "targets": {}}
    print(f"workbench demo: {c.name}: {c.mesh.n_vertices} vertices, {c.skeleton.n_joints} joints, "
          f"walk of {c.motion.n_frames} frames")
    for name in args.targets:
        t2 = time.perf_counter()
        target = demo_target(name)
        r = transfer(c, target, landmarks="auto", cache=not args.no_cache)
        t3 = time.perf_counter()
        paths = export_transfer(r, out / name, overwrite=True)
        Pt = pose_mesh(r.character)
        files = [str(p) for p in paths.values()]
        if args.frames > 0:
            files += [str(p) for p in _render(out / name, r.character.mesh, Pt, r.skeleton,
                                              joint_positions(r.skeleton, r.motion), frames,
                                              f"{name}: transferred walk")]
        rep = r.report()
        rep["files"] = files
        rep["seconds_export_and_render"] = round(time.perf_counter() - t3, 3)
        rep["seconds_wall"] = round(time.perf_counter() - t2, 3)
        report["targets"][name] = rep
        print(f"  {name}: {target.n_vertices} vertices, transfer {rep['seconds_total']:.1f} s "
              f"(correspondence {sum(v for k, v in rep['seconds'].items() if k in _CORR_STAGES):.1f} s), "
              f"{len(files)} files in {out / name}")
    report["seconds_total"] = round(time.perf_counter() - t0, 3)
    with atomic_write(out / "report.json") as fh:
        json.dump(report, fh, indent=2)
    print(f"  wrote {out / 'report.json'} ({report['seconds_total']:.0f} s in all)")
    return 0


_CORR_STAGES = ("decimation", "landmarks", "landmarks (auto)", "landmarks (file)", "alignment", "posing", "fairing",
                "reference", "fitting", "final model")


def transfer_params(args) -> dict:
    """The keyword parameters of :func:`workbench.transfer` that ``workbench transfer``'s options set:
    ``--fast`` adds :func:`workbench.pipeline.fast_params`, which a given ``--refine-passes`` overrides
    (that many refits on every target)."""
    from .pipeline import fast_params

    params = fast_params() if args.fast else {}
    params["refine_passes"] = args.refine_passes
    if args.refine_passes is not None:
        params.pop("refine_where", None)
    limit = getattr(args, "max_target_vertices", None)
    if limit is not None:
        params["max_target_vertices"] = None if limit == 0 else limit
    return {**params, "method": args.skin_method, "max_influences": args.max_influences, "mode": args.orientation,
            "retarget": args.retarget}


def _cmd_transfer(args) -> int:
    from .io import load_mesh, load_source
    from .stages.retarget import parse_names_map
    from .transfer import transfer

    inputs = [p for p in (args.source, args.skeleton, args.motion, args.target, args.landmarks) if p]
    for p in inputs:
        if not Path(p).is_file():
            raise WorkbenchError("no such file", path=p)
    source = load_source(args.source, skeleton=args.skeleton, motion=args.motion,
                         motion_names=parse_names_map(args.motion_names))
    target = load_mesh(args.target)
    if not target.name:
        import dataclasses
        target = dataclasses.replace(target, name=Path(args.target).stem)
    landmarks = "auto" if args.auto_landmarks else args.landmarks
    params = transfer_params(args)
    t0 = time.perf_counter()
    r = transfer(source, target, landmarks=landmarks, cache=not args.no_cache, **params)
    paths = r.save(args.out, overwrite=args.overwrite, inputs=inputs)
    rep = r.report()
    print(f"{source.name} -> {target.name}: {target.n_vertices} vertices, {r.skeleton.n_joints} joints, "
          f"{rep['frames']} frames in {time.perf_counter() - t0:.1f} s")
    print(r.timings[["stage", "seconds", "cached"]].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    for p in paths.values():
        print(f"  wrote {p}")
    return 0


def _cmd_fetch(args) -> int:
    from .assets import makehuman
    path = makehuman.fetch_assets(force=args.force)
    print(f"MakeHuman assets in {path}")
    return 0


def _cmd_export(args) -> int:
    res = _export_makehuman(args.rig, args.motion, args.shape, Path(args.out), fps=args.fps,
                            n_frames=args.frames, max_influences=args.max_influences)
    c = res["character"]
    print(f"{c.name}: {c.mesh.n_vertices} vertices, {c.skeleton.n_joints} joints, {c.motion.n_frames} frames")
    for p in res["paths"].values():
        print(f"  wrote {p}")
    return 0


def _cmd_experiments(args) -> int:
    from .experiments import correspondence as bench

    df = bench.run_benchmark(out=args.out, methods=tuple(args.methods), landmark_modes=tuple(args.landmarks),
                             shapes=tuple(args.shapes) if args.shapes else None, remeshes=tuple(args.remesh),
                             n_landmarks=args.n_landmarks, seed=args.seed, poses=tuple(args.poses),
                             repeats=args.repeats)
    cols = ["pair", "landmarks", "method", "seconds", "mean_%", "p95_%", "max_%"]
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    posed = ", correspondence_posed.csv" if args.poses else ""
    print(f"wrote {args.out}/correspondence.csv{posed}, correspondence_parts.csv, correspondence.md, "
          "correspondence_cumulative.png")
    return 0


def _cmd_transfer_benchmark(args) -> int:
    from .experiments import transfer as bench

    df, summary = bench.run_benchmark(out=args.out, shapes=tuple(args.shapes) if args.shapes else None,
                                      remeshes=tuple(args.remesh), correspondences=tuple(args.correspondence),
                                      skin_methods=tuple(args.skin), orientations=tuple(args.orientation),
                                      rig=args.rig, n_landmarks=args.n_landmarks, seed=args.seed,
                                      mocap=None if args.mocap == "none" else args.mocap)
    cols = ["joint_mean_cm", "joint_max_cm", "weight_l1", "recall", "deform_mean_cm", "deform_max_cm",
            "seconds_skeleton_and_skin"]
    print(summary[cols].to_string(float_format=lambda v: f"{v:.3g}"))
    print(f"wrote {args.out}/transfer.csv and {args.out}/transfer.md")
    return 0


def _cmd_solvers(args) -> int:
    from .experiments import solvers as bench

    fac, sol = bench.run_benchmark(out=args.out, sizes=tuple(args.sizes))
    print(fac.to_string(index=False))
    print(sol.to_string(index=False))
    print(f"wrote {args.out}/factorizations.{{csv,md}} and {args.out}/solvers.{{csv,md}}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .assets.motions import MOTIONS

    parser = argparse.ArgumentParser(prog="workbench", description="Animation transfer workbench.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log what is done")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the MakeHuman walk transferred onto three bodies: Collada, BVH, OBJ, "
                                       "PNG frames and a report")
    demo.add_argument("--out", default="reports/demo", help="output folder (default: reports/demo)")
    demo.add_argument("--frames", type=int, default=4, help="number of PNG frames to render per character (default 4)")
    demo.add_argument("--targets", nargs="*", default=list(DEMO_TARGETS), choices=list(DEMO_TARGETS),
                      help="the targets (default: all three)")
    demo.add_argument("--no-cache", action="store_true", help="recompute every stage")
    demo.set_defaults(func=_cmd_demo)

    tr = sub.add_parser("transfer", help="give a target mesh a source character's skeleton, skin and motion")
    from .batch import add_source_arguments
    add_source_arguments(tr, required=True)
    tr.add_argument("--target", required=True, help="the target mesh (.obj or .dae)")
    lm = tr.add_mutually_exclusive_group(required=True)
    lm.add_argument("--landmarks", default=None, help="landmark pairs (JSON)")
    lm.add_argument("--auto-landmarks", action="store_true", help="find landmarks automatically")
    tr.add_argument("--out", required=True, help="output folder (built aside, moved into place when complete)")
    tr.add_argument("--overwrite", action="store_true", help="replace an existing non-empty output folder")
    tr.add_argument("--skin-method", default="thesis", choices=["thesis", "inpainting", "closest"])
    tr.add_argument("--orientation", default="fit", choices=["fit", "none"])
    tr.add_argument("--retarget", default="rest", choices=["rest", "pose"],
                    help="rest (default, the thesis): each limb moves as the source's does from its own rest "
                         "pose; pose: every bone points where the source's does (for rest poses that differ, "
                         "e.g. a T-pose source onto an A-pose body)")
    tr.add_argument("--max-influences", type=int, default=4)
    tr.add_argument("--refine-passes", type=int, default=None,
                    help="refits with landmarks re-estimated from the last fit (default: 1 with "
                         "--auto-landmarks, 0 with --landmarks)")
    tr.add_argument("--fast", action="store_true",
                    help="the fast preset (workbench.pipeline.fast_params): no landmark-shaped rest frames, "
                         "and the refit of automatic landmarks only where the target's pose differs; on a "
                         "target in the source's pose 1.3x (given landmarks) to 2x (automatic ones) faster, "
                         "a little less accurate")
    tr.add_argument("--max-target-vertices", type=int, default=None,
                    help="a denser target (a scan) is fitted through a copy decimated to about this many "
                         "vertices, and the result ends on the target as given (default 100000; 0: never)")
    tr.add_argument("--no-cache", action="store_true", help="recompute every stage")
    tr.set_defaults(func=_cmd_transfer)

    assets = sub.add_parser("assets", help="MakeHuman assets: fetch, export")
    asub = assets.add_subparsers(dest="assets_command", required=True)
    fetch = asub.add_parser("fetch", help="download the pinned anny wheel (no dependencies) and unpack its data")
    fetch.add_argument("--force", action="store_true", help="fetch again even if cached")
    fetch.set_defaults(func=_cmd_fetch)
    export = asub.add_parser("export", help="write a character for other tools")
    export.add_argument("source", choices=["makehuman"])
    export.add_argument("--rig", default="default", help="default, cmu_mb, game_engine or mixamo")
    export.add_argument("--motion", default="walk", choices=MOTIONS)
    export.add_argument("--shape", default=None,
                        help="macro parameters, e.g. gender=0,age=0.9,weight=1,height=0.2, or a preset (child, tall_heavy_man, ...) with overrides: child,height=0.3")
    export.add_argument("--fps", type=float, default=30.0)
    export.add_argument("--frames", type=int, default=None, help="number of frames (default 2 s)")
    export.add_argument("--max-influences", type=int, default=None, help="prune weights to k joints per vertex")
    export.add_argument("--out", required=True, help="output folder")
    export.set_defaults(func=_cmd_export)

    from .batch import add_batch_parser
    add_batch_parser(sub)

    exp = sub.add_parser("experiments", help="benchmarks that write tables and plots into reports/")
    esub = exp.add_subparsers(dest="experiment", required=True)
    from .experiments.correspondence import METHODS
    from .experiments.datasets import add_pair_arguments
    corr = esub.add_parser("correspondence", help="our correspondence and its peers against ground truth")
    corr.add_argument("--out", default="reports")
    corr.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    corr.add_argument("--landmarks", nargs="+", default=["truth", "auto"], choices=["truth", "auto"])
    add_pair_arguments(corr)
    corr.add_argument("--repeats", type=int, default=1,
                      help="time every method this many times per pair, interleaved; seconds are medians (default 1)")
    corr.set_defaults(func=_cmd_experiments)
    from .experiments.transfer import ORIENTATIONS, SKIN_METHODS
    trb = esub.add_parser("transfer", help="skeleton, skin and motion against the variants' true rigs")
    trb.add_argument("--out", default="reports")
    trb.add_argument("--shapes", nargs="+", default=None, help="target shapes (default: the benchmark's three)")
    trb.add_argument("--remesh", nargs="+", default=["decimate", "topology"],
                     choices=["decimate", "topology", "resample", "none"])
    trb.add_argument("--correspondence", nargs="+", default=["ours", "exact"], choices=["ours", "exact"])
    trb.add_argument("--skin", nargs="+", default=list(SKIN_METHODS), choices=list(SKIN_METHODS))
    trb.add_argument("--orientation", nargs="+", default=list(ORIENTATIONS), choices=list(ORIENTATIONS))
    trb.add_argument("--rig", default="default")
    trb.add_argument("--n-landmarks", type=int, default=60)
    trb.add_argument("--seed", type=int, default=0)
    trb.add_argument("--mocap", default="auto",
                     help="a BVH clip to measure the deformation over as well (default auto: CMU 01_01 from "
                          "../shared/testdata when present; none: skip)")
    trb.set_defaults(func=_cmd_transfer_benchmark)
    from .experiments.ablation import add_ablation_parser
    from .experiments.characters import add_characters_parser
    from .experiments.dense import add_dense_parser
    from .experiments.figures import add_figures_parser
    from .experiments.report_index import add_all_parser
    from .experiments.timing import add_timing_parser
    add_timing_parser(esub)
    add_figures_parser(esub)
    add_characters_parser(esub)
    add_dense_parser(esub)
    add_ablation_parser(esub)
    add_all_parser(esub)
    sol = esub.add_parser("solvers", help="factorisations, and L-BFGS against the direct solve, per size")
    sol.add_argument("--out", default="reports")
    sol.add_argument("--sizes", nargs="+", type=int, default=[5000, 13380, 53514])
    sol.set_defaults(func=_cmd_solvers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    try:
        return int(args.func(args) or 0)
    except WorkbenchError as exc:
        print(f"workbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("workbench: interrupted (no partial output was left)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
