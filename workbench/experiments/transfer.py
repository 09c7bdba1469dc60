"""The transfer benchmark: skeleton, skin and motion against the MakeHuman variants' true rigs.

Source: MakeHuman's default character with a rig and a generated walk.
Targets: the correspondence benchmark's shape variants, decimated or carried
onto another topology (:func:`workbench.experiments.datasets.correspondence_pair`,
not moved, so the variants' true rigs apply as they are). For each pair the
correspondence is ours (60 true landmarks, as in the correspondence benchmark)
or the exact one (the variant's own vertices), and every combination of skin
method and orientation mode is run. Measured against the truth:

- joints: distance of each transferred joint to the variant's rig joint
  (placed by MakeHuman's own strategy on the variant), cm and % of height;
- bones: angle between transferred and true bone directions (parent -> joint);
  and the angle of the orientation correction (the true rest frames are the
  source's, so any correction is an error on these targets);
- weights: mean per-vertex L1 against the true weights at the target's
  vertices (the variant's weights at each target vertex's surface point on
  the variant, limited to the same number of influences), influence-set
  precision and recall;
- deformation: every frame of the walk, the target posed with the transferred
  rig against the variant posed with its true rig (the same walk, retargeted
  to the true skeleton), at each target vertex's surface point; mean and max, cm.

The baseline "closest" weights are Blender's Nearest Face Interpolated data
transfer: each target vertex takes the weights interpolated at its closest
point on the (similarity-aligned) source, with our skeleton.

The generated walk is gentle; the same deformation is also measured over a real
mocap clip (CMU 01_01 from the shared test data: hops, a crouch, a turn), played on
the source's rig by bone directions (:func:`workbench.stages.retarget.adapt_motion`)
and taken at 30 frames per second, for the thesis' skin with both orientation modes
(``transfer_mocap.csv`` and a section of ``transfer.md``).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.sparse as sp

from .._files import atomic_write
from ..metrics import weight_errors
from .tables import markdown_table
from .timing import machine_line
from ..errors import WorkbenchError

__all__ = ["SKIN_METHODS", "ORIENTATIONS", "run_pair", "run_benchmark", "bone_angles", "mocap_motion"]

SKIN_METHODS = ("thesis", "thesis-nofilter", "inpainting", "closest")
ORIENTATIONS = ("fit", "none")
_UNITS_CM = 10.0          # MakeHuman is in decimetres


def bone_angles(P: np.ndarray, T: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """``(B,) float64``: degrees between bones ``parent -> joint`` of joint sets `P` and `T` ``(J, 3)`` (non-zero bones)."""
    out = []
    for j, p in enumerate(parents):
        if p < 0:
            continue
        a, b = P[j] - P[p], T[j] - T[p]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na > 1e-9 and nb > 1e-9:
            out.append(np.degrees(np.arccos(np.clip(a @ b / (na * nb), -1, 1))))
    return np.asarray(out)


def mocap_motion(skeleton, path: str | Path, *, fps: float = 30.0):
    """A BVH clip of another skeleton played by `skeleton` (:func:`~workbench.stages.retarget.adapt_motion`),
    every ``round(clip fps / fps)``-th frame.

    Parameters
    ----------
    skeleton : Skeleton
        The source's.
    path : str or Path
        The BVH clip.
    fps : float, keyword-only
        Frames per second to keep (at most the clip's).

    Returns
    -------
    Motion
        For `skeleton`, named after the file.
    """
    from ..io.bvh import read_bvh
    from ..stages.retarget import adapt_motion

    path = Path(path)
    if not fps > 0:
        raise WorkbenchError(f"transfer benchmark: fps must be positive, got {fps}")
    clip_skeleton, clip = read_bvh(path)
    step = max(1, int(round(clip.fps / fps)))
    clip = dataclasses.replace(clip.frames(slice(None, None, step)), frame_time=clip.frame_time * step, name=path.stem)
    return adapt_motion(skeleton, clip_skeleton, clip)


def _truth(pair, rig_name: str, shape: str, source_character, walk):
    """The variant's true rig, each target vertex's surface point on the variant, true weights and poses."""
    from ..assets import makehuman as mh
    from ..geometry.closest import ClosestPointQuery
    from ..skinning import forward_kinematics, joint_positions, linear_blend_skinning
    from ..stages.retarget import retarget_motion
    from ..stages.skin import barycentric_matrix

    from .datasets import TARGET_SHAPES

    spec = TARGET_SHAPES.get(shape, shape)
    rig = mh.load_rig(rig_name, shape=mh.Shape.parse(spec))
    variant = mh.load_body_mesh(mh.Shape.parse(spec))
    cp = ClosestPointQuery(variant.V, variant.F).query(pair.target.V)
    B = barycentric_matrix(cp.faces, cp.barycentric, variant.F, variant.n_vertices)      # (m, n)
    true_motion = retarget_motion(source_character.skeleton, walk, rig.skeleton)
    P = linear_blend_skinning(variant.V, rig.skin, forward_kinematics(rig.skeleton, true_motion))
    P_t = np.stack([B @ P[f] for f in range(len(P))])
    return {"joints": joint_positions(rig.skeleton), "weights": B @ rig.skin.weights, "poses": P_t,
            "rig": rig, "variant": variant}


def run_pair(pair, shape: str, *, rig: str = "default", correspondences=("ours", "exact"),
             skin_methods=SKIN_METHODS, orientations=ORIENTATIONS, n_landmarks: int = 60, seed: int = 0,
             cache=True, max_influences: int = 4, motion=None) -> list[dict]:
    """Every combination for one pair; one row each (see the module notes for the columns).

    `motion`: what the source plays (a Motion of its rig's skeleton on MakeHuman's default character,
    e.g. :func:`mocap_motion`); the generated walk by default. The rows' ``motion`` column names it.
    """
    from ..assets import makehuman as mh
    from ..assets.motions import generate_motion
    from ..pipeline import Pipeline
    from ..skinning import joint_positions, pose_mesh
    from ..stages.alignment import Alignment
    from ..stages.skin import closest_point_weights, limit_influences
    from ..transfer import TransferPipeline
    from .correspondence import truth_landmarks

    source = mh.load_character(rig, shape=mh.Shape())
    walk = generate_motion(source.skeleton, "walk") if motion is None else motion
    source = source.with_motion(walk)
    truth = _truth(pair, rig, shape, source, walk)
    T_w = limit_influences(truth["weights"], max_influences)
    height = pair.height
    rows = []
    lm, _ = truth_landmarks(pair, n_landmarks, seed=seed)
    aligned = Alignment(cache=cache).run(source.mesh, pair.target, lm).aligned      # for the baseline
    for corr in correspondences:
        t0 = time.perf_counter()
        if corr == "ours":
            new_source = Pipeline(cache=cache).run(source.mesh, pair.target, lm).new_source
        elif corr == "exact":
            new_source = source.mesh.with_vertices(truth["variant"].V)
        else:
            raise WorkbenchError(f"transfer benchmark: unknown correspondence {corr!r}")
        t_corr = time.perf_counter() - t0
        for method in skin_methods:
            for mode in orientations:
                skin_params = {"method": "thesis", "filtering": method != "thesis-nofilter"} \
                    if method.startswith("thesis") else {"method": "inpainting" if method == "inpainting" else "thesis"}
                # the transfer stages are always computed, so their seconds are real
                tp = TransferPipeline(cache=False, mode=mode, max_influences=max_influences, skin=skin_params)
                t1 = time.perf_counter()
                res = tp.rig(source, pair.target, new_source)
                seconds = {r["stage"]: r["seconds"] for r in res["rows"]}
                character = res["character"]
                if method == "closest":       # Blender's Nearest Face Interpolated, on the aligned source
                    t2 = time.perf_counter()
                    Wc = closest_point_weights(aligned, source.skin.weights, pair.target,
                                               max_influences=max_influences)
                    seconds["skin"] = time.perf_counter() - t2
                    character = dataclasses.replace(character, skin=dataclasses.replace(character.skin, weights=Wc))
                t_rig = time.perf_counter() - t1
                J = joint_positions(res["skeleton"])
                je = np.linalg.norm(J - truth["joints"], axis=1)
                ba = bone_angles(J, truth["joints"], source.skeleton.parents)
                we = weight_errors(character.skin.weights, T_w)
                P = pose_mesh(character)
                D = P - truth["poses"]
                de = np.linalg.norm(D, axis=2)
                # without each frame's mean offset: the body's shape against the truth's, not where it walked to
                dc = np.linalg.norm(D - D.mean(axis=1, keepdims=True), axis=2)
                rows.append({
                    "pair": pair.name, "correspondence": corr, "skin": method, "orientation": mode,
                    "source_vertices": source.mesh.n_vertices, "target_vertices": pair.target.n_vertices,
                    "joints": source.skeleton.n_joints, "motion": walk.name or "walk", "frames": walk.n_frames,
                    "joint_mean_cm": je.mean() * _UNITS_CM, "joint_median_cm": np.median(je) * _UNITS_CM,
                    "joint_max_cm": je.max() * _UNITS_CM, "joint_mean_%": 100 * je.mean() / height,
                    "joint_max_%": 100 * je.max() / height,
                    "bone_angle_mean_deg": float(ba.mean()), "bone_angle_max_deg": float(ba.max()),
                    "correction_mean_deg": float(res["orientation"].angles.mean()),
                    **we,
                    "deform_mean_cm": de.mean() * _UNITS_CM, "deform_max_cm": de.max() * _UNITS_CM,
                    "deform_centred_mean_cm": dc.mean() * _UNITS_CM,
                    "deform_rest_mean_cm": de[0].mean() * _UNITS_CM if walk.n_frames else np.nan,
                    "seconds_correspondence": t_corr,
                    "seconds_joints": seconds.get("joints", 0.0), "seconds_orientation": seconds.get("orientation", 0.0),
                    "seconds_motion": seconds.get("motion", 0.0), "seconds_skin": seconds.get("skin", 0.0),
                    "seconds_skeleton_and_skin": sum(seconds.get(k, 0.0) for k in ("joints", "orientation", "motion",
                                                                                     "skin", "assemble")),
                    "seconds_rig_wall": t_rig,
                })
    return rows


def _mocap_lines(mocap: pd.DataFrame | None, cols: list) -> list:
    if mocap is None or not len(mocap):
        return []
    keys = ["correspondence", "skin", "orientation"]
    walk = mocap.attrs.get("walk")
    lines = [f"## Over a mocap clip ({mocap['motion'].iloc[0]}, {int(mocap['frames'].iloc[0])} frames at 30 fps)", "",
             "The same pairs and truth, the source playing CMU's clip (hops, a crouch, a turn) on its rig by bone "
             "directions (`workbench.stages.retarget.adapt_motion`), the thesis' skin. Medians over pairs; "
             "the walk's medians beside them for the same combinations.", "",
             markdown_table(mocap.groupby(keys, sort=False)[cols].median(), index=True), ""]
    if walk is not None:
        lines += ["Deformation over the motion, cm (medians over pairs; centred: without each frame's mean "
                  "offset, i.e. the body's shape, not where it has travelled to):", "",
                  "| correspondence | orientation | walk mean | walk max | walk centred | clip mean | clip max "
                  "| clip centred |", "|---|---|---|---|---|---|---|---|"]
        what = ["deform_mean_cm", "deform_max_cm", "deform_centred_mean_cm"]
        clip = mocap.groupby(["correspondence", "orientation"], sort=False)[what].median()
        for (corr, mode), r in clip.iterrows():
            w = walk.get((corr, mode), (np.nan,) * 3)
            lines.append(f"| {corr} | {mode} | " + " | ".join(f"{v:.3g}" for v in (*w, *r.to_numpy())) + " |")
        lines.append("")
    return lines


def _markdown(df: pd.DataFrame, summary: pd.DataFrame, machine: str, mocap: pd.DataFrame | None = None) -> str:
    cols = ["joint_mean_cm", "joint_max_cm", "bone_angle_mean_deg", "correction_mean_deg", "weight_l1",
            "precision", "recall", "deform_mean_cm", "deform_max_cm", "seconds_skeleton_and_skin"]
    lines = ["# Transfer benchmark", "",
             "Source: MakeHuman default character (13380 vertices), `default` rig, generated walk. "
             "Targets: shape variants decimated to 40 % of the faces or carried onto the `notoes` topology, "
             "not moved. Truth: each variant's own rig (MakeHuman's placement on the variant, the artists' "
             "weights), posed with the same walk. Medians over the pairs; units cm (MakeHuman: dm x 10).",
             "", f"Machine: {machine}", "",
             "Targets of the issue: joint error <= 1 cm mean, weight L1 <= 0.1, deformation <= 1 cm mean over "
             "the walk, skeleton + skin <= 2 s for 13380 -> ~5000 vertices.", "",
             "## Medians over pairs", "",
             markdown_table(summary, index=True), "",
             *_mocap_lines(mocap, cols),
             "## Every pair", "",
             markdown_table(df, ["pair", "correspondence", "skin", "orientation"] + cols),
             ""]
    return "\n".join(lines)


def run_benchmark(*, out: str | Path = "reports", shapes=None, remeshes=("decimate", "topology"),
                  correspondences=("ours", "exact"), skin_methods=SKIN_METHODS, orientations=ORIENTATIONS,
                  rig: str = "default", n_landmarks: int = 60, seed: int = 0, cache=True,
                  progress: bool = True, mocap: str | Path | None = "auto") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run the benchmark and write ``transfer.csv`` and ``transfer.md`` into `out`.

    `mocap`: a BVH clip the pairs are also measured over (``transfer_mocap.csv``, the thesis' skin,
    both orientations); ``"auto"``: CMU 01_01 from the shared test data when it is there; None: none.

    Returns
    -------
    (pandas.DataFrame, pandas.DataFrame)
        One row per (pair, correspondence, skin method, orientation); and the medians over pairs.
    """
    from tqdm import tqdm

    from .datasets import TARGET_SHAPES, correspondence_pair

    shapes = tuple(TARGET_SHAPES) if shapes is None else tuple(shapes)
    jobs = [(s, r) for s in shapes for r in remeshes]
    rows = []
    for k, (shape, remesh) in enumerate(tqdm(jobs, desc="transfer benchmark", disable=not progress)):
        pair = correspondence_pair(shape, remesh=remesh, move=False, seed=seed + k)
        rows += run_pair(pair, shape, rig=rig, correspondences=correspondences, skin_methods=skin_methods,
                         orientations=orientations, n_landmarks=n_landmarks, seed=seed, cache=cache)
    df = pd.DataFrame(rows)
    keys = ["correspondence", "skin", "orientation"]
    cols = ["joint_mean_cm", "joint_max_cm", "bone_angle_mean_deg", "correction_mean_deg", "weight_l1",
            "precision", "recall", "deform_mean_cm", "deform_max_cm", "seconds_skeleton_and_skin"]
    summary = df.groupby(keys, sort=False)[cols].median()
    if mocap == "auto":
        from .characters import default_testdata
        mocap = default_testdata() / "cmu_01_01.bvh"
        mocap = mocap if mocap.is_file() else None
    clip = None
    if mocap is not None:
        from ..assets import makehuman as mh
        clip_motion = mocap_motion(mh.load_character(rig, shape=mh.Shape()).skeleton, mocap)
        clip_rows = []
        for k, (shape, remesh) in enumerate(tqdm(jobs, desc="transfer benchmark (mocap)", disable=not progress)):
            pair = correspondence_pair(shape, remesh=remesh, move=False, seed=seed + k)
            clip_rows += run_pair(pair, shape, rig=rig, correspondences=correspondences, skin_methods=("thesis",),
                                  orientations=orientations, n_landmarks=n_landmarks, seed=seed, cache=cache,
                                  motion=clip_motion)
        clip = pd.DataFrame(clip_rows)
        clip.attrs["walk"] = {k: tuple(v) for k, v in df[df.skin == "thesis"].groupby(
            ["correspondence", "orientation"], sort=False)[["deform_mean_cm", "deform_max_cm",
                                                            "deform_centred_mean_cm"]].median().iterrows()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "transfer.csv") as fh:
        df.to_csv(fh, index=False)
    if clip is not None:
        with atomic_write(out / "transfer_mocap.csv") as fh:
            clip.to_csv(fh, index=False)
    with atomic_write(out / "transfer.md") as fh:
        fh.write(_markdown(df, summary, machine_line(), clip))
    return df, summary
