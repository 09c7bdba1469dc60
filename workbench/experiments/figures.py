"""The thesis' figures (chapter 6) reproduced: PNGs in ``reports/figures/`` and the numbers behind them.

``workbench experiments figures`` writes, for each figure, ``reports/figures/<stem>.png`` (the
picture), ``reports/figures/<stem>.json`` (the numbers, the landmarks used, the command) and then
``reports/figures.md``, which shows every figure found there beside its numbers.

=========================  ====================================================  =========
figure                     what                                                  landmarks
=========================  ====================================================  =========
6.1-6.3 ``alignment``      MakeHuman's body and a rotated, scaled, translated    truth
                           copy (same topology): before / after the similarity
                           alignment, and the whole correspondence's error
6.4-6.6 ``face``           the head (body vertices above the ``neck02`` joint)   truth
                           onto the head of another variant, decimated
6.7-6.8 ``dissimilar``     the default body onto the muscular man carried onto   auto
                           another topology (``notoes``)
6.10-6.13 ``skeleton``     the ``default`` rig of the tall heavy man onto the    truth
                           child (decimated), against MakeHuman's own child rig
6.14-6.19 ``poses``        the default character's walk on the demo's three      auto
                           targets (:data:`workbench.cli.DEMO_TARGETS`)
6.9, 6.20 ``timing``       ``reports/timing_correspondence.png`` and
                           ``reports/timing_transfer.png`` (made by
                           ``workbench experiments timing``), linked
=========================  ====================================================  =========

Truth landmarks are source vertices chosen by farthest-point sampling with
their true positions snapped onto the target
(:func:`workbench.experiments.correspondence.truth_landmarks`): they isolate
the stage a figure is about from the quality of automatic landmarks, and are
the only kind a head can have (automatic landmarks look for a whole body).
``auto`` is :func:`workbench.stages.landmarks.auto_landmarks`, what a user
without landmarks gets.

Every figure has a ``size``: ``"full"`` uses the MakeHuman meshes as they are
(13380-vertex sources); ``"small"`` decimates sources and targets (about
2000 and 800-1300 vertices) so the notebook and the tests run in seconds. A
decimated source keeps its truth and its skin: each of its vertices is a
surface point of the full mesh, evaluated on the variant (truth) and
interpolating the full mesh's weights (as ``workbench.experiments.timing``
does). Errors are in % of the target's height unless said otherwise;
seconds are the stages' computing times (``computed_seconds``, also when a
stage came from the cache).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Character, Mesh

__all__ = ["SIZES", "FIGURES", "alignment_figure", "face_figure", "dissimilar_figure", "skeleton_figure",
           "poses_figure", "timing_figures", "TIMING_PLOTS", "run_figures", "write_figures_markdown", "head_submesh",
           "add_figures_parser", "cmd_figures"]

SIZES = ("full", "small")

#: per size: source fraction of the MakeHuman body, target fractions and the other topology used
_SETTINGS = {
    "full": {"source": 1.0, "head_source": 1.0, "head_target": 0.4, "skeleton_target": 0.4,
             "topology": "notoes", "demo_target": 1.0},
    "small": {"source": 0.15, "head_source": 0.35, "head_target": 0.4, "skeleton_target": 0.06,
              "topology": "notoes_collapse10pc", "demo_target": 0.1},
}
_CM = 10.0                      # MakeHuman is in decimetres
_COMMAND = "workbench experiments figures"


# ------------------------------------------------------------------ helpers
def _settings(size: str) -> dict:
    if size not in _SETTINGS:
        raise WorkbenchError(f"figures: size must be one of {', '.join(SIZES)}, got {size!r}")
    return _SETTINGS[size]


def _out(out) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _reduced(mesh: Mesh, fraction: float):
    """`mesh` decimated to `fraction` of its faces, and each kept vertex as a surface point of `mesh`.

    Returns ``(reduced mesh, faces, barycentric)``; with ``fraction == 1`` the
    mesh itself and each vertex as a corner of one of its faces.
    """
    from ..geometry.closest import ClosestPointQuery
    from .datasets import decimate

    if fraction >= 1:
        small = mesh
    else:
        small, _ = decimate(mesh, fraction)
        small = Mesh(small.V, small.F, name=f"{mesh.name}[{small.n_vertices}]")
    cp = ClosestPointQuery(mesh.V, mesh.F).query(small.V)
    return small, np.asarray(cp.faces), np.asarray(cp.barycentric)


def _reduced_character(character: Character, fraction: float) -> Character:
    """The character on its mesh decimated to `fraction`; weights interpolated at each kept vertex."""
    import scipy.sparse as sp

    from ..model import Skin
    from ..stages.skin import barycentric_matrix

    if fraction >= 1:
        return character
    mesh = character.mesh
    small, faces, bary = _reduced(mesh, fraction)
    B = barycentric_matrix(faces, bary, mesh.F, mesh.n_vertices)
    W = sp.csr_matrix(B @ character.skin.weights)
    W.eliminate_zeros()
    W = sp.csr_matrix(sp.diags(1.0 / np.asarray(W.sum(axis=1)).ravel()) @ W)
    k = max(1, int(np.diff(W.indptr).max()))
    skin = Skin(W, character.skin.inverse_bind, character.skin.bind_shape, max_influences=k)
    name = f"{character.name}[{small.n_vertices}]"
    return Character(Mesh(small.V, small.F, name=name), character.skeleton, skin, motion=character.motion,
                     name=name)


def _evaluate(mesh: Mesh, faces, bary) -> np.ndarray:
    from ..geometry.closest import evaluate
    return evaluate(mesh, faces, bary)


def head_submesh(mesh: Mesh, cut_height: float) -> tuple[Mesh, np.ndarray]:
    """The part of `mesh` above the plane ``y = cut_height``, as a clean mesh.

    Keeps the faces whose three corners are above the plane, then the largest
    connected piece of them; vertices no kept face uses are dropped.

    Returns
    -------
    Mesh
        The submesh (``vertex_map``: each vertex's index in `mesh`).
    (k,) int64
        The same indices (apply them to a mesh of the same topology, e.g. a
        shape variant, to cut it the same way).
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    above = mesh.V[:, 1] > cut_height
    F = mesh.F[above[mesh.F].all(axis=1)]
    if len(F) == 0:
        raise WorkbenchError(f"head_submesh: no face of {mesh.name or 'the mesh'} lies above y = {cut_height:g}")
    n = mesh.n_vertices
    A = sp.coo_matrix((np.ones(3 * len(F)), (F.ravel(), np.roll(F, 1, axis=1).ravel())), shape=(n, n))
    _, label = connected_components(A, directed=False)
    face_label = label[F[:, 0]]
    F = F[face_label == np.bincount(face_label).argmax()]
    used = np.unique(F)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Mesh(mesh.V[used], remap[F], name=f"{mesh.name}-head", vertex_map=used), used


def _truth_landmarks(source: Mesh, target: Mesh, truth: np.ndarray, n: int, seed: int):
    from .correspondence import truth_landmarks
    from .datasets import CorrespondencePair
    pair = CorrespondencePair("figure", source, target, truth, float(np.ptp(target.V[:, 1])))
    return truth_landmarks(pair, n, seed=seed)[0]


def _seconds(timings, stages=None) -> float:
    t = timings if stages is None else timings[timings.stage.isin(stages)]
    return float(t["computed_seconds"].sum())


def _save(plotter, path: Path) -> str:
    from ..viz.views import screenshot
    screenshot(plotter, path)
    plotter.close()
    return str(path)


def _viz():
    """The drawing functions (viz/ is the only package that imports pyvista; its plotters configure it)."""
    from ..viz import views
    return views


def _result(figure: str, title: str, stem: str, pngs: list, numbers: dict, *, landmarks: str, size: str,
            command: str, notes: str, t0: float) -> dict:
    clean = {}
    for k, v in numbers.items():
        if isinstance(v, (bool, np.bool_)):
            clean[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            clean[k] = int(v)
        elif isinstance(v, (float, np.floating)):
            clean[k] = float(v)
        else:
            clean[k] = v
    return {"figure": figure, "title": title, "stem": stem, "png": [str(p) for p in pngs], "numbers": clean,
            "landmarks": landmarks, "size": size, "command": command, "notes": notes,
            "wall_seconds": time.perf_counter() - t0}


def _command(name: str, size: str) -> str:
    return f"{_COMMAND} --only {name}" + (" --size small" if size == "small" else "")


def _error_stats(prefix: str, e: np.ndarray) -> dict:
    return {f"{prefix}mean_%": float(e.mean()), f"{prefix}p95_%": float(np.percentile(e, 95)),
            f"{prefix}max_%": float(e.max())}


# ------------------------------------------------------------------ Fig. 6.1-6.3
def alignment_figure(*, size: str = "full", out="reports/figures", cache=True, n_landmarks: int = 60,
                     seed: int = 0, scale: float = 1.3, angles=(35.0, 12.0, -6.0),
                     translation=(4.0, -1.5, 2.5)) -> dict:
    """Fig. 6.1-6.3: a transformed copy with the same topology, before and after the alignment.

    The target is the source (MakeHuman's default body) moved by ``x -> s R x + t``
    (`scale`; `angles`: yaw, pitch, roll in degrees, extrinsic ``yxz`` (scipy's lowercase axes);
    `translation` in dm). Landmarks: `n_landmarks` true pairs (the same vertex
    on both). The whole correspondence then runs on the pair: on a copy it
    should give every vertex back.

    Returns
    -------
    dict
        ``figure``, ``title``, ``png`` (paths), ``landmarks``, ``size``,
        ``command``, ``notes``, ``wall_seconds`` and ``numbers``:
        ``true_scale``, ``recovered_scale``, ``scale_error``, ``angle_error_deg``,
        ``translation_error_dm``, ``residual_before_mean_%`` / ``residual_after_mean_%``
        (landmarks), ``vertex_residual_after_max_%`` (every vertex of the aligned
        source against its copy), ``mean_%`` / ``p95_%`` / ``max_%`` of the
        final correspondence, ``seconds_alignment``, ``seconds_correspondence``.
    """
    from scipy.spatial.transform import Rotation

    from ..assets import makehuman as mh
    from ..metrics import correspondence_errors
    from ..pipeline import correspond

    t0 = time.perf_counter()
    st = _settings(size)
    out = _out(out)
    source, _, _ = _reduced(mh.load_body_mesh(mh.Shape()), st["source"])
    R = Rotation.from_euler("yxz", angles, degrees=True).as_matrix()
    t = np.asarray(translation, dtype=np.float64)
    target = Mesh(scale * source.V @ R.T + t, source.F, name="transformed copy")
    height = scale * float(np.ptp(source.V[:, 1]))
    lm = _truth_landmarks(source, target, target.V, n_landmarks, seed)
    res = correspond(source, target, lm, cache=cache)
    S = res.alignment.transform
    angle = float(np.degrees(Rotation.from_matrix(S.R @ R.T).magnitude()))
    err = correspondence_errors(res.new_source.V, target.V, height)
    vertex_after = 100 * np.linalg.norm(res.aligned.V - target.V, axis=1) / height
    numbers = {
        "vertices": source.n_vertices, "landmarks": len(lm),
        "true_scale": scale, "recovered_scale": S.s, "scale_error": abs(S.s - scale),
        "angle_error_deg": angle, "translation_error_dm": float(np.linalg.norm(S.t - t)),
        "residual_before_mean_%": float(100 * res.alignment.residual_before.mean() / height),
        "residual_after_mean_%": float(100 * res.alignment.residual.mean() / height),
        "vertex_residual_after_max_%": float(vertex_after.max()),
        **_error_stats("", err["per_vertex"]),
        "seconds_alignment": _seconds(res.timings, ["alignment"]),
        "seconds_correspondence": _seconds(res.timings),
    }
    views = _viz()
    p = views.panels_side_by_side([
        {"meshes": [source, target], "labels": ["source", "target"], "title": "before alignment"},
        {"meshes": [res.aligned, target], "labels": ["aligned source", "target"], "title": "after alignment"},
        {"meshes": res.new_source, "values": err["per_vertex"], "scalar_bar_title": "error (% of height)",
         "title": "new source: error"},
    ], panel_size=(480, 640))
    png = _save(p, out / "fig6_01_alignment.png")
    notes = (f"Target: the source moved by s = {scale:g}, yaw/pitch/roll {tuple(angles)} deg, "
             f"t = {tuple(translation)} dm. Landmarks: true pairs (the same vertex on both). "
             "Residuals in % of the target's height.")
    return _result("6.1-6.3", "Alignment of a transformed copy (same topology)", "fig6_01_alignment", [png],
                   numbers, landmarks="truth", size=size, command=_command("alignment", size), notes=notes, t0=t0)


# ------------------------------------------------------------------ Fig. 6.4-6.6
def face_figure(*, size: str = "full", out="reports/figures", cache=True, shape: str = "old_heavy_short_woman",
                cut_joint: str = "neck02", n_landmarks: int = 60, seed: int = 0) -> dict:
    """Fig. 6.4-6.6: a face region with detail, onto another person's head, remeshed.

    Source: the head of MakeHuman's default body, the vertices above the
    height of the `cut_joint` joint of its ``default`` rig
    (:func:`head_submesh`). Target: the same vertices of the `shape` variant
    (so the truth is known), decimated to 40 % of its faces. Landmarks: true
    pairs. The error map is on the new source (source topology, target shape).

    Returns
    -------
    dict
        As :func:`alignment_figure`; ``numbers``: ``source_vertices``,
        ``target_vertices``, ``head_height_cm``, ``mean_%`` / ``p95_%`` /
        ``max_%`` of the head's height, ``mean_mm``, ``flipped``, ``seconds``.
    """
    from ..assets import makehuman as mh
    from ..metrics import correspondence_errors, flipped_triangles
    from ..pipeline import correspond
    from ..skinning import joint_positions
    from .datasets import decimate

    t0 = time.perf_counter()
    st = _settings(size)
    out = _out(out)
    body = mh.load_body_mesh(mh.Shape())
    variant = mh.load_body_mesh(mh.Shape.parse(shape))
    rig = mh.load_rig("default", shape=mh.Shape())
    cut = float(joint_positions(rig.skeleton)[rig.skeleton.index(cut_joint), 1])
    head, used = head_submesh(body, cut)
    head_v = Mesh(variant.V[used], head.F, name=f"{shape}-head")
    source, faces, bary = _reduced(head, st["head_source"])
    source = Mesh(source.V, source.F, name="default head")
    truth = _evaluate(head_v, faces, bary)
    target, _ = decimate(head_v, st["head_target"])
    target = Mesh(target.V, target.F, name=f"{shape} head, decimated")
    height = float(np.ptp(target.V[:, 1]))
    lm = _truth_landmarks(source, target, truth, n_landmarks, seed)
    res = correspond(source, target, lm, cache=cache)
    err = correspondence_errors(res.new_source.V, truth, height)
    numbers = {
        "source_vertices": source.n_vertices, "target_vertices": target.n_vertices, "landmarks": len(lm),
        "head_height_cm": height * _CM, **_error_stats("", err["per_vertex"]),
        "mean_mm": float(np.linalg.norm(res.new_source.V - truth, axis=1).mean() * 100),
        "flipped": flipped_triangles(truth, res.new_source.V, source.F),
        "seconds": _seconds(res.timings),
    }
    views = _viz()
    p = views.panels_side_by_side([
        {"meshes": source, "title": f"source: default head ({source.n_vertices} v)"},
        {"meshes": target, "title": f"target: {shape.replace('_', ' ')} ({target.n_vertices} v)"},
        {"meshes": res.new_source, "values": err["per_vertex"], "scalar_bar_title": "error (% of head height)",
         "title": "new source: error"},
    ], share_frame=False, panel_size=(460, 560))
    png = _save(p, out / "fig6_04_face.png")
    notes = (f"Head = body vertices above the `{cut_joint}` joint (y = {cut:.2f} dm), largest piece; "
             f"{head.n_vertices} vertices at full size. Target: the same vertices of `{shape}`, decimated to "
             f"{st['head_target']:.0%} of the faces, not moved. Landmarks: true pairs (automatic ones need a whole "
             "body). Errors in % of the target head's height.")
    return _result("6.4-6.6", "A face region with detail", "fig6_04_face", [png], numbers, landmarks="truth",
                   size=size, command=_command("face", size), notes=notes, t0=t0)


# ------------------------------------------------------------------ Fig. 6.7-6.8
def dissimilar_figure(*, size: str = "full", out="reports/figures", cache=True, shape: str = "muscular_man",
                      landmarks: str = "auto", n_landmarks: int = 60, seed: int = 0) -> dict:
    """Fig. 6.7-6.8: two dissimilar characters on different topologies.

    Source: MakeHuman's default body. Target: the `shape` variant carried onto
    MakeHuman's ``notoes`` topology (12272 vertices; ``small``: the 1229-vertex
    ``notoes_collapse10pc``) by :func:`~workbench.experiments.datasets.carry_topology`.
    `landmarks`: ``"auto"`` (default) or ``"truth"``.

    Returns
    -------
    dict
        As :func:`alignment_figure`; ``numbers``: vertex counts, ``mean_%`` /
        ``p95_%`` / ``max_%``, ``flipped``, ``lr_swap_%``, ``target_height_cm``,
        ``seconds`` (correspondence) and ``seconds_landmarks``.
    """
    from ..assets import makehuman as mh
    from ..metrics import correspondence_errors, flipped_triangles, left_right_swaps
    from ..pipeline import correspond
    from .datasets import carry_topology

    t0 = time.perf_counter()
    st = _settings(size)
    out = _out(out)
    body = mh.load_body_mesh(mh.Shape())
    variant = mh.load_body_mesh(mh.Shape.parse(shape))
    source, faces, bary = _reduced(body, st["source"])
    source = Mesh(source.V, source.F, name="default body")
    truth = _evaluate(variant, faces, bary)
    target = carry_topology(mh.load_topology(st["topology"]), mh.load_body_mesh(None), variant)
    target = Mesh(target.V, target.F, name=f"{shape} on {st['topology']}")
    height = float(np.ptp(target.V[:, 1]))
    lm = _landmarks(landmarks, source, target, truth, n_landmarks, seed)
    res = correspond(source, target, lm, cache=cache)
    err = correspondence_errors(res.new_source.V, truth, height)
    lateral = source.V[:, 0] - np.median(source.V[:, 0])
    numbers = {
        "source_vertices": source.n_vertices, "target_vertices": target.n_vertices, "landmarks": len(res.landmarks),
        "target_height_cm": height * _CM, **_error_stats("", err["per_vertex"]),
        "flipped": flipped_triangles(truth, res.new_source.V, source.F),
        "lr_swap_%": left_right_swaps(res.new_source.V, truth, lateral),
        "seconds_landmarks": _seconds(res.timings, [s for s in res.timings.stage if s.startswith("landmarks")]),
        "seconds": _seconds(res.timings),
    }
    views = _viz()
    label = shape.replace("_", " ")
    p = views.panels_side_by_side([
        {"meshes": source, "title": f"source: default ({source.n_vertices} v)"},
        {"meshes": target, "title": f"target: {label} ({target.n_vertices} v)"},
        {"meshes": [res.new_source, target], "labels": ["new source", "target"], "title": "new source on target"},
        {"meshes": res.new_source, "values": err["per_vertex"], "scalar_bar_title": "error (% of height)",
         "title": "new source: error"},
    ], panel_size=(400, 640))
    png = _save(p, out / "fig6_07_dissimilar.png")
    notes = (f"Target: `{shape}` carried onto the `{st['topology']}` topology, not moved. Landmarks: "
             f"{_landmark_words(landmarks)}. Truth: each source vertex's surface point on the `{shape}` variant.")
    return _result("6.7-6.8", "Two dissimilar characters, different topologies", "fig6_07_dissimilar", [png],
                   numbers, landmarks=landmarks, size=size, command=_command("dissimilar", size), notes=notes, t0=t0)


def _landmarks(kind: str, source: Mesh, target: Mesh, truth: np.ndarray, n: int, seed: int):
    if kind == "truth":
        return _truth_landmarks(source, target, truth, n, seed)
    if kind == "auto":                     # found by the pipeline's own (cached, timed) stage
        return "auto"
    raise WorkbenchError(f"figures: landmarks must be 'truth' or 'auto', got {kind!r}")


def _landmark_words(kind: str) -> str:
    return ("true pairs (farthest-point sampled source vertices, their true positions snapped onto the target)"
            if kind == "truth" else "automatic (`auto_landmarks`)")


# ------------------------------------------------------------------ Fig. 6.10-6.13
def skeleton_figure(*, size: str = "full", out="reports/figures", cache=True, source_shape: str = "tall_heavy_man",
                    target_shape: str = "child", rig: str = "default", landmarks: str = "truth",
                    n_landmarks: int = 60, seed: int = 0) -> dict:
    """Fig. 6.10-6.13: a tall source's skeleton transferred onto a short target.

    Source: the `rig` on MakeHuman's `source_shape`. Target: the `target_shape`
    body decimated to 40 % of its faces (``small``: 6 %), not moved, so the rig
    MakeHuman places on that variant is the truth. `landmarks`: ``"truth"``
    (default; the source's vertices on the target variant) or ``"auto"``.

    Returns
    -------
    dict
        As :func:`alignment_figure`; ``numbers``: heights, ``joints``,
        ``joint_mean_cm`` / ``joint_median_cm`` / ``joint_max_cm`` /
        ``joint_mean_%`` (of the target's height), ``worst_joint``,
        ``bone_angle_mean_deg``, ``root_scale``, ``seconds_correspondence``,
        ``seconds_skeleton`` (joints + orientation), ``seconds_total``, and the
        count and mean error of each placement method (``coefficients``, ``parent``...).
    """
    from ..assets import makehuman as mh
    from ..skinning import joint_positions
    from ..transfer import transfer
    from .datasets import decimate
    from .transfer import bone_angles

    t0 = time.perf_counter()
    st = _settings(size)
    out = _out(out)
    full = mh.load_character(rig, shape=mh.Shape.parse(source_shape))
    source = _reduced_character(full, st["source"])
    short = mh.load_body_mesh(mh.Shape.parse(target_shape))
    target, _ = decimate(short, st["skeleton_target"])
    target = Mesh(target.V, target.F, name=f"{target_shape} decimated")
    faces, bary = _surface(full.mesh, source.mesh)
    truth = _evaluate(short, faces, bary)
    lm = _landmarks(landmarks, source.mesh, target, truth, n_landmarks, seed)
    res = transfer(source, target, lm, cache=cache)
    true_rig = mh.load_rig(rig, shape=mh.Shape.parse(target_shape))
    if true_rig.skeleton.names != res.skeleton.names:
        raise WorkbenchError("skeleton figure: the true rig's joints differ from the transferred skeleton's")
    J, T = joint_positions(res.skeleton), joint_positions(true_rig.skeleton)
    e = np.linalg.norm(J - T, axis=1) * _CM
    t_height = float(np.ptp(target.V[:, 1]))
    methods = np.asarray(res.joints.method).astype(str)
    numbers = {
        "source_vertices": source.mesh.n_vertices, "target_vertices": target.n_vertices,
        "source_height_cm": float(np.ptp(source.mesh.V[:, 1])) * _CM, "target_height_cm": t_height * _CM,
        "joints": res.skeleton.n_joints, "joint_mean_cm": float(e.mean()), "joint_median_cm": float(np.median(e)),
        "joint_max_cm": float(e.max()), "joint_mean_%": float(e.mean() / (t_height * _CM) * 100),
        "worst_joint": res.skeleton.names[int(e.argmax())],
        "bone_angle_mean_deg": float(bone_angles(J, T, res.skeleton.parents).mean()),
        "root_scale": float(res.root_scale),
        "seconds_correspondence": _seconds(res.correspondence.timings),
        "seconds_skeleton": _seconds(res.timings, ["joints", "orientation"]),
        "seconds_total": _seconds(res.timings),
    }
    for m in sorted(set(methods)):
        numbers[f"{m}_joints"] = int((methods == m).sum())
        numbers[f"{m}_mean_cm"] = float(e[methods == m].mean())
    views = _viz()
    src_label, tgt_label = source_shape.replace("_", " "), target_shape.replace("_", " ")
    p = views.skeleton_side_by_side(
        [source.mesh, target], [source.skeleton, res.skeleton], [joint_positions(source.skeleton), J],
        titles=[f"source: {src_label}", f"target: {tgt_label}, transferred"], categories=[None, methods])
    png1 = _save(p, out / "fig6_10_skeletons.png")
    p = views.skeleton_side_by_side([target], [res.skeleton], [J], titles=[f"{tgt_label}: transferred (red) "
                                                                            "and MakeHuman's rig (green)"],
                                    categories=[methods], reference_joints=[T], reference_label="MakeHuman's rig",
                                    window_size=(640, 720))
    png2 = _save(p, out / "fig6_12_skeleton_truth.png")
    notes = (f"Source: `{rig}` rig on `{source_shape}`; target: `{target_shape}` decimated to "
             f"{st['skeleton_target']:.0%} of the faces, not moved. Truth: MakeHuman's `{rig}` rig placed on "
             f"`{target_shape}`. Landmarks: {_landmark_words(landmarks)}.")
    return _result("6.10-6.13", "Skeleton transfer, tall to short", "fig6_10_skeleton", [png1, png2], numbers,
                   landmarks=landmarks, size=size, command=_command("skeleton", size), notes=notes, t0=t0)


def _surface(full: Mesh, small: Mesh):
    from ..geometry.closest import ClosestPointQuery
    cp = ClosestPointQuery(full.V, full.F).query(small.V)
    return np.asarray(cp.faces), np.asarray(cp.barycentric)


# ------------------------------------------------------------------ Fig. 6.14-6.19
#: short row titles of the demo's targets
DEMO_LABELS = {"tall_heavy_man": "tall heavy man", "child": "child", "muscular_man_notoes": "muscular man"}


def poses_figure(*, size: str = "full", out="reports/figures", cache=True, targets=None, motion: str = "walk",
                 n_shown: int = 4, landmarks: str = "auto") -> dict:
    """Fig. 6.14-6.19: one source's motion on three targets, at the same frames.

    Source: MakeHuman's default character with the generated `motion`; targets:
    the demo's (:data:`workbench.cli.DEMO_TARGETS`: tall heavy man, child,
    muscular man on ``notoes``; ``small``: decimated to 10 %), each given the
    source's rig by :func:`workbench.transfer` with `landmarks` (anything it
    accepts; default ``"auto"``, as the demo). Shown:
    `n_shown` frames a quarter of a gait cycle (1 s) apart, a row per character.

    Returns
    -------
    dict
        As :func:`alignment_figure`; ``numbers``: ``frames``, ``fps``,
        ``frames_shown``, ``source_vertices``, and per target
        ``<name>_vertices``, ``<name>_seconds`` (whole transfer),
        ``<name>_correspondence_seconds``, ``<name>_root_scale``,
        ``<name>_pose_seconds`` (every frame, linear blend skinning).
    """
    from ..assets import makehuman as mh
    from ..assets.motions import generate_motion
    from ..cli import DEMO_TARGETS, demo_target
    from ..skinning import pose_mesh
    from ..transfer import transfer
    from .datasets import decimate

    t0 = time.perf_counter()
    st = _settings(size)
    out = _out(out)
    names = list(DEMO_TARGETS) if targets is None else list(targets)
    full = mh.load_character("default", shape=mh.Shape())
    source = _reduced_character(full, st["source"])
    walk = generate_motion(source.skeleton, motion)
    source = source.with_motion(walk)
    frames = np.unique(np.round(np.arange(n_shown) * walk.fps / 4).astype(int).clip(0, walk.n_frames - 1))
    rows = [("source", source)]
    numbers = {"frames": walk.n_frames, "fps": float(walk.fps), "frames_shown": len(frames),
               "source_vertices": source.mesh.n_vertices}
    for name in names:
        target = demo_target(name)
        if st["demo_target"] < 1:
            small, _ = decimate(target, st["demo_target"])
            target = Mesh(small.V, small.F, name=name)
        res = transfer(source, target, landmarks, cache=cache)
        t1 = time.perf_counter()
        pose_mesh(res.character)
        numbers[f"{name}_vertices"] = target.n_vertices
        numbers[f"{name}_seconds"] = _seconds(res.timings)
        numbers[f"{name}_correspondence_seconds"] = _seconds(res.correspondence.timings)
        numbers[f"{name}_root_scale"] = float(res.root_scale)
        numbers[f"{name}_pose_seconds"] = time.perf_counter() - t1
        rows.append((DEMO_LABELS.get(name, name.replace("_", " ")), res.character))
    views = _viz()
    chars = [c for _, c in rows]
    p = views.poses_side_by_side([c.mesh for c in chars], [pose_mesh(c, frames=frames) for c in chars],
                                 titles=[n for n, _ in rows], labels=[f"frame {f}" for f in frames],
                                 share_frame=False, panel_size=(300, 400))
    png = _save(p, out / "fig6_14_poses.png")
    notes = (f"Source: `default` rig on MakeHuman's default character, generated `{motion}` "
             f"({walk.n_frames} frames at {walk.fps:g} fps); targets: {', '.join(f'`{n}`' for n in names)}"
             + (f", decimated to {st['demo_target']:.0%}" if st["demo_target"] < 1 else "")
             + f". Landmarks: {_landmark_words(landmarks)}. Each row has its own camera, fixed over its frames.")
    return _result("6.14-6.19", "One motion on three targets", "fig6_14_poses", [png], numbers,
                   landmarks=landmarks, size=size, command=_command("poses", size), notes=notes, t0=t0)


# ------------------------------------------------------------------ Fig. 6.9 and 6.20
TIMING_PLOTS = {"6.9": "timing_correspondence.png", "6.20": "timing_transfer.png"}


def timing_figures(reports_dir="reports") -> dict:
    """Fig. 6.9 and 6.20: the timing plots of ``workbench experiments timing``, if they exist.

    They are linked where that command writes them (``reports/``), not copied.

    Returns
    -------
    dict
        ``figure``, ``title``, ``png`` (the plots present), ``missing`` (those
        absent), ``command``, ``numbers`` (``slope_<stage or total>``: the fitted
        log-log slopes, when ``reports/timing_runs.csv`` and the timing module
        give them), ``notes``.
    """
    reports = Path(reports_dir)
    present = [str(reports / f) for f in TIMING_PLOTS.values() if (reports / f).is_file()]
    missing = [f for f in TIMING_PLOTS.values() if not (reports / f).is_file()]
    numbers, notes = {}, "Seconds against source vertices, log-log, per stage and in total; see timing.md."
    runs = reports / "timing_runs.csv"
    if runs.is_file():
        try:
            import pandas as pd

            from . import timing
            sl = timing.slopes(pd.read_csv(runs))
            sl = sl[sl.kind == "seconds"]
            for r in sl.itertuples():
                if np.isfinite(r.slope):
                    numbers[f"slope_{str(r.quantity).replace(' ', '_')}"] = float(r.slope)
        except Exception as exc:                  # the numbers are in timing.md anyway
            notes += f" (slopes not read: {type(exc).__name__})"
    if missing:
        notes += f" Missing: {', '.join(missing)} (run `workbench experiments timing`)."
    return {"figure": "6.9, 6.20", "title": "Time against vertex count", "stem": "timing", "png": present,
            "missing": missing, "numbers": numbers, "landmarks": "truth", "size": "-",
            "command": "workbench experiments timing", "notes": notes, "wall_seconds": 0.0}


# ------------------------------------------------------------------ all of them
#: name -> function, in the thesis' order
FIGURES = {"alignment": alignment_figure, "face": face_figure, "dissimilar": dissimilar_figure,
           "skeleton": skeleton_figure, "poses": poses_figure}
_STEMS = ["fig6_01_alignment", "fig6_04_face", "fig6_07_dissimilar", "fig6_10_skeleton", "fig6_14_poses"]


def run_figures(*, size: str = "full", out="reports", only=None, cache=True, progress: bool = True) -> dict:
    """Make the figures (all, or those named in `only`), then ``out/figures.md``.

    Each figure's PNGs and ``<stem>.json`` go to ``out/figures/``;
    ``figures.md`` is rebuilt from every JSON there (so a figure made alone
    keeps the others' entries) plus the timing plots.

    Returns
    -------
    dict
        name -> the figure's result dict (see :func:`alignment_figure`), plus
        ``"timing"`` (:func:`timing_figures`) and ``"markdown"`` (the path written).
    """
    from tqdm import tqdm

    _settings(size)
    names = list(FIGURES) if not only else list(only)
    bad = [n for n in names if n not in FIGURES]
    if bad:
        raise WorkbenchError(f"figures: unknown figure(s) {bad}, expected some of {', '.join(FIGURES)}")
    reports = _out(out)
    folder = _out(reports / "figures")
    results = {}
    for name in tqdm(names, desc="figures", disable=not progress):
        r = FIGURES[name](size=size, out=folder, cache=cache)
        results[name] = r
        stored = dict(r, png=[Path(p).relative_to(reports).as_posix() if Path(p).is_relative_to(reports) else p
                              for p in r["png"]])
        with atomic_write(folder / f"{r['stem']}.json") as fh:
            json.dump(stored, fh, indent=2)
    results["timing"] = timing_figures(reports)
    results["markdown"] = write_figures_markdown(reports)
    return results


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
    return str(v)


def write_figures_markdown(reports_dir="reports") -> Path:
    """``reports/figures.md``: every figure of ``reports/figures/*.json``, its image, numbers and command."""
    reports = Path(reports_dir)
    folder = reports / "figures"
    entries = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            entries.append(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError):
            continue
    rank = {stem: i for i, stem in enumerate(_STEMS)}
    entries.sort(key=lambda e: (rank.get(e.get("stem"), len(rank)), str(e.get("stem"))))
    lines = ["# The thesis' figures, reproduced", "",
             "Each figure of the thesis' chapter 6 as a PNG, beside the numbers that back it and the command "
             f"that made it. All at once: `{_COMMAND}` (`--size small` for a quick run). Errors are in % of the "
             "target's height unless the name says otherwise; seconds are the stages' computing times on this "
             "machine. Notebook: `notebooks/08_experiments.ipynb`.", ""]
    if not entries:
        lines += [f"No figure yet: run `{_COMMAND}`.", ""]
    for e in entries:
        lines += [f"## Fig. {e['figure']} · {e['title']}", ""]
        for png in e.get("png", []):
            rel = Path(png).as_posix()
            lines += [f"![Fig. {e['figure']}]({rel})", ""]
        lines += [e.get("notes", ""), ""]
        lines += ["| number | value |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in e.get("numbers", {}).items()]
        lines += ["", f"Landmarks: {e.get('landmarks')}; size: {e.get('size')}; made in "
                      f"{e.get('wall_seconds', 0):.1f} s. Command: `{e.get('command')}`.", ""]
    t = timing_figures(reports)
    lines += ["## Fig. 6.9 and 6.20 · Time against vertex count", ""]
    for png in t["png"]:
        lines += [f"![timing]({Path(png).relative_to(reports).as_posix()})", ""]
    for m in t["missing"]:
        lines += [f"- `{m}`: not yet generated (`workbench experiments timing`)"]
    if t["missing"]:
        lines += [""]
    if t["numbers"]:
        lines += ["| number | value |", "|---|---|"] + [f"| {k} | {_fmt(v)} |" for k, v in t["numbers"].items()] + [""]
    lines += [t["notes"] + " Tables: [timing.md](timing.md). Command: `workbench experiments timing`.", ""]
    path = reports / "figures.md"
    with atomic_write(path) as fh:
        fh.write("\n".join(lines))
    return path


# ------------------------------------------------------------------ command line
def add_figures_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``figures`` to the ``workbench experiments`` subparsers (``set_defaults(func=cmd_figures)``)."""
    p = subparsers.add_parser("figures", help="the thesis' figures (ch. 6) as PNGs with their numbers: "
                                              "reports/figures/ and reports/figures.md")
    p.add_argument("--out", default="reports", help="report folder (default: reports); PNGs go to OUT/figures/")
    p.add_argument("--size", default="full", choices=list(SIZES),
                   help="full: the MakeHuman meshes as they are; small: decimated, for a quick look (default full)")
    p.add_argument("--only", nargs="+", default=None, choices=list(FIGURES), help="make only these figures")
    p.add_argument("--no-cache", action="store_true", help="recompute every stage")
    p.set_defaults(func=cmd_figures)
    return p


def cmd_figures(args) -> int:
    """Run :func:`run_figures` from parsed arguments and print each figure's files and key numbers; returns 0."""
    import os
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")          # the figures are files: never open a window
    res = run_figures(size=args.size, out=args.out, only=args.only, cache=not args.no_cache)
    for name, r in res.items():
        if name in ("timing", "markdown"):
            continue
        nums = ", ".join(f"{k} {_fmt(v)}" for k, v in list(r["numbers"].items())[:8])
        print(f"Fig. {r['figure']} ({name}, {r['wall_seconds']:.1f} s): {nums}")
        for p in r["png"]:
            print(f"  wrote {p}")
    t = res["timing"]
    print("Fig. 6.9, 6.20: " + (", ".join(t["png"]) if t["png"] else "") +
          (f" missing {', '.join(t['missing'])} (workbench experiments timing)" if t["missing"] else ""))
    print(f"wrote {res['markdown']}")
    return 0
