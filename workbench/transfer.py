"""The whole transfer: correspondence -> joints -> orientation -> motion -> skin -> one character.

:func:`transfer` gives an unrigged target mesh the source character's
skeleton, skin and motion (thesis chapters 3-5). Every stage is cached on
disk like the correspondence stages, so re-running with one changed
parameter recomputes that stage and those after it.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import WorkbenchError
from .model import Character, Mesh, Motion, Skin
from .pipeline import CorrespondenceResult, Pipeline, _STAGE_PARAMS, _route, _timings
from .skinning import bind_pose_character, rest_inverse_bind
from .stages.joints import JointParams, JointPlacement, JointResult
from .stages.orientation import Orientation, OrientationParams, OrientationResult
from .skinning import joint_positions
from .stages.joints import kabsch
from .stages.retarget import heading_of, retarget_motion, root_scale
from .stages.skin import SkinTransfer, SkinTransferParams, SkinTransferResult

__all__ = ["transfer", "TransferResult", "TransferPipeline"]

_TRANSFER_PARAMS = {**_STAGE_PARAMS, "joints": JointParams, "orientation": OrientationParams,
                    "skin": SkinTransferParams}


@dataclass(frozen=True, eq=False)
class TransferResult:
    """Everything :func:`transfer` made.

    Attributes
    ----------
    new_source : Mesh
        Source topology, target shape.
    skeleton : Skeleton
        The transferred skeleton (source names, hierarchy and channels).
    skin : Skin
        ``(m, J)`` weights on the target's vertices, rest-pose inverse binds.
    motion : Motion or None
        The source's motion on the transferred skeleton.
    character : Character
        The target mesh rigged with `skeleton` and `skin`, moving with `motion`.
    source : Character
        The source as used: in its bind pose, and without the zero-area and duplicate faces and
        the vertices on no face that the correspondence dropped (their skin rows with them;
        ``correspondence.source_vertex_map`` and ``source_face_map`` map back).
    correspondence : CorrespondenceResult
    joints : JointResult
    orientation : OrientationResult
    skin_transfer : SkinTransferResult
    root_scale : float
        The translation scale of the motion (leg-length ratio).
    root_turn : (3, 3) float64 or None
        The rotation applied to the motion's root translation.
    retarget : {"rest", "pose"}
        How the motion's rotations were carried over (``OrientationParams.retarget``).
    timings : pandas.DataFrame
        One row per stage: ``seconds`` (this call), ``cached``, ``computed_seconds`` (what
        computing the stage took, also when it came from the cache), vertex counts.
    """

    new_source: Mesh
    skeleton: object
    skin: Skin
    motion: Motion | None
    character: Character
    source: Character
    correspondence: CorrespondenceResult
    joints: JointResult
    orientation: OrientationResult
    skin_transfer: SkinTransferResult
    root_scale: float
    root_turn: np.ndarray | None
    timings: pd.DataFrame = field(repr=False)
    retarget: str = "rest"

    def report(self) -> dict:
        """Counts, seconds per stage and quality figures, as plain JSON-ready values."""
        c = self.character
        residual = self.correspondence.final.residual
        t = self.timings
        return {
            "source": self.source.name, "target": c.mesh.name,
            "source_vertices": int(self.source.mesh.n_vertices), "target_vertices": int(c.mesh.n_vertices),
            "target_faces": int(c.mesh.n_faces), "joints": int(c.skeleton.n_joints),
            # the stages up to the fit used a decimated copy of a denser target (workbench.stages.decimation)
            "fit_target_vertices": int(c.mesh.n_vertices if self.correspondence.fit_target is None
                                       else self.correspondence.fit_target.n_vertices),
            "frames": int(self.motion.n_frames) if self.motion is not None else 0,
            "landmarks": int(len(self.correspondence.landmarks)),
            "max_influences": int(c.skin.max_influences),
            "mean_influences": float(c.skin.influences().mean()),
            "root_scale": float(self.root_scale),
            "retarget": self.retarget,
            "quality": {
                "correspondence_residual_mean": float(residual.mean()),
                "correspondence_residual_max": float(residual.max()),
                "alignment_landmark_residual_mean": float(self.correspondence.alignment.residual.mean()),
                "joint_reproduction_max": float(self.joints.reproduction.max()),
                "orientation_angle_mean_deg": float(self.orientation.angles.mean()),
                "orientation_angle_max_deg": float(self.orientation.angles.max()),
            },
            "seconds": {str(r.stage): round(float(r.seconds), 4) for r in t.itertuples()},
            "seconds_total": round(float(t.seconds.sum()), 4),
        }

    def save(self, outdir: str | os.PathLike, *, overwrite: bool = False, inputs=()) -> dict:
        """Write the character (``.dae``), skeleton + motion (``.bvh``), meshes (``.obj``) and ``report.json``.

        See :func:`workbench.stages.export.export_transfer`.
        """
        from .stages.export import export_transfer
        return export_transfer(self, outdir, overwrite=overwrite, inputs=inputs)


def _check_source(source: Character) -> Character:
    if not isinstance(source, Character):
        raise WorkbenchError(f"transfer: source must be a Character (mesh + skeleton + skin), "
                             f"got {type(source).__name__}")
    W = source.skin.weights.tocsc()
    used = np.diff(W.indptr) > 0
    if not used.any():
        raise WorkbenchError("transfer: the source's skin has no weights")
    return bind_pose_character(source)


def _as_corresponded(source: Character, correspondence: CorrespondenceResult) -> Character:
    """The source as its correspondence used it: the faces and vertices that
    :func:`workbench.pipeline.correspond` dropped (zero-area and duplicate faces, vertices on no
    face) dropped here too, the kept vertices' skin rows kept; `source` itself when none was."""
    if not isinstance(correspondence, CorrespondenceResult):
        raise WorkbenchError(f"transfer: correspondence must be a CorrespondenceResult, "
                             f"got {type(correspondence).__name__}")
    new, n = correspondence.new_source, source.mesh.n_vertices
    keep, faces = correspondence.source_vertex_map, correspondence.source_face_map
    if keep is None and faces is None:
        if new.n_vertices != n or new.n_faces != source.mesh.n_faces:
            raise WorkbenchError("transfer: the given correspondence is for another source")
        return source
    keep = np.arange(n) if keep is None else keep
    if len(keep) != new.n_vertices or (len(keep) and keep.max() >= n) or \
            (faces is not None and (faces.max() >= source.mesh.n_faces or len(faces) != new.n_faces)):
        raise WorkbenchError("transfer: the given correspondence is for another source")
    mesh = dataclasses.replace(new, V=source.mesh.V[keep], name=source.mesh.name)
    skin = dataclasses.replace(source.skin, weights=source.skin.weights[keep])
    return dataclasses.replace(source, mesh=mesh, skin=skin)


class TransferPipeline:
    """The correspondence stages and the transfer stages, each with its parameters."""

    def __init__(self, *, cache: bool | str | os.PathLike = True, **params):
        routed = _route(params, _TRANSFER_PARAMS, who="transfer")
        corr = {k: routed[k] for k in _STAGE_PARAMS}
        self.correspondence = Pipeline(cache=cache, **corr)
        self.joints = JointPlacement(JointParams(**routed["joints"]), cache=cache)
        self.orientation = Orientation(OrientationParams(**routed["orientation"]), cache=cache)
        self.skin = SkinTransfer(SkinTransferParams(**routed["skin"]), cache=cache)

    def run(self, source: Character, target: Mesh, landmarks="auto", *, motion: Motion | None = None,
            correspondence: CorrespondenceResult | None = None) -> TransferResult:
        if not isinstance(target, Mesh):
            raise WorkbenchError(f"transfer: target must be a Mesh, got {type(target).__name__}")
        if motion is not None:
            if not isinstance(motion, Motion):
                raise WorkbenchError(f"transfer: motion must be a Motion, got {type(motion).__name__}")
            source = source.with_motion(motion) if isinstance(source, Character) else source
        source = _check_source(source)
        if correspondence is None:
            correspondence = self.correspondence.run(source.mesh, target, landmarks)
        source = _as_corresponded(source, correspondence)
        rows = [dict(r) for r in correspondence.timings.to_dict("records")]
        rig = self.rig(source, target, correspondence.new_source,
                       frame_rotation=correspondence.alignment.transform.R)
        rows += rig.pop("rows")
        timings = _timings(rows)
        timings["source_vertices"] = source.mesh.n_vertices
        timings["target_vertices"] = target.n_vertices
        return TransferResult(new_source=correspondence.new_source, source=source, correspondence=correspondence,
                              timings=timings, **rig)

    def rig(self, source: Character, target: Mesh, new_source: Mesh, *, frame_rotation=None) -> dict:
        """The transfer stages alone, from a given new source (e.g. a known correspondence).

        `frame_rotation` is the source-to-target rotation that turns the
        motion's root translation, reduced as ``OrientationParams.root_turn``
        says (default: the best rigid fit of the joints).

        Returns
        -------
        dict
            ``skeleton``, ``skin``, ``motion``, ``character``, ``joints``, ``orientation``,
            ``skin_transfer``, ``root_scale``, ``root_turn`` ((3, 3), the turn of the root's translation,
            see `frame_rotation`; None without a motion), ``retarget`` (the mode) and ``rows`` (the timing rows).
        """
        if new_source.n_vertices != source.mesh.n_vertices:
            raise WorkbenchError(f"transfer: the new source has {new_source.n_vertices} vertices, "
                                 f"the source {source.mesh.n_vertices} (where the correspondence dropped "
                                 f"vertices on no face, give the source as it used it: transfer(..., "
                                 f"correspondence=...) does that, and TransferResult.source is it)")
        rows = []
        W = source.skin.weights

        def timed(stage, label, *inputs):
            cached = stage.is_cached(*inputs)
            t0 = time.perf_counter()
            res = stage.run(*inputs)
            rows.append({"stage": label, "seconds": time.perf_counter() - t0, "cached": cached,
                         "computed_seconds": float(res.seconds)})
            return res

        jr = timed(self.joints, "joints", source.mesh, source.skeleton, W, new_source)
        orr = timed(self.orientation, "orientation", source.mesh, source.skeleton, W, new_source, jr.positions)
        skeleton = orr.skeleton
        t0 = time.perf_counter()
        scale = root_scale(source.skeleton, skeleton)
        moved = None
        if source.motion is not None:
            Q = kabsch(joint_positions(source.skeleton), jr.positions) if frame_rotation is None \
                else np.asarray(frame_rotation, dtype=np.float64)
            turn = self.orientation.params.root_turn
            Q = heading_of(Q) if turn == "heading" else np.eye(3) if turn == "none" else Q
            moved = retarget_motion(source.skeleton, source.motion, skeleton, frame_rotation=Q, scale=scale,
                                    mode=self.orientation.params.retarget, corrections=orr.corrections)
        else:
            Q = None
        rows.append({"stage": "motion", "seconds": time.perf_counter() - t0, "cached": False})
        sr = timed(self.skin, "skin", new_source, W, target)
        t0 = time.perf_counter()
        skin = Skin(sr.weights, rest_inverse_bind(skeleton), max_influences=self.skin.params.max_influences)
        character = Character(target, skeleton, skin, motion=moved,
                              name=f"{source.name or 'source'}->{target.name or 'target'}")
        rows.append({"stage": "assemble", "seconds": time.perf_counter() - t0, "cached": False})
        return {"skeleton": skeleton, "skin": skin, "motion": moved, "character": character, "joints": jr,
                "orientation": orr, "skin_transfer": sr, "root_scale": scale, "root_turn": Q,
                "retarget": self.orientation.params.retarget, "rows": rows}


def transfer(source: Character, target: Mesh, landmarks="auto", *, motion: Motion | None = None,
             cache: bool | str | os.PathLike = True, correspondence: CorrespondenceResult | None = None,
             **params) -> TransferResult:
    """Give `target` the source character's skeleton, skin and motion.

    Parameters
    ----------
    source : Character
        A rigged source: mesh ``(n, 3)``, skeleton (``J`` joints), skin ``(n, J)``,
        optionally a motion. Moved to its bind pose first if its skeleton rests elsewhere.
    target : Mesh
        Any humanoid mesh, ``m`` vertices, any topology.
    landmarks : path, Landmarks or "auto"
        Landmark pairs between source and target (see :func:`workbench.correspond`).
    motion : Motion, keyword-only, optional
        A motion of the source skeleton to use instead of ``source.motion``.
    cache : bool or path, keyword-only
        The stage cache (see :func:`workbench.correspond`).
    correspondence : CorrespondenceResult, keyword-only, optional
        Reuse a correspondence already computed for this pair.
    **params
        Stage parameters, flat (``mu1=10``, ``w2=1e-3``, ``mode="none"``,
        ``method="inpainting"``, ``max_influences=8``) or by stage
        (``fitting={...}``, ``joints={...}``, ``orientation={...}``, ``skin={...}``).

    Returns
    -------
    TransferResult
        ``.new_source``, ``.skeleton``, ``.skin``, ``.motion``, ``.character``,
        ``.timings`` and ``.save(outdir)``.

    Examples
    --------
    >>> from workbench.assets.synthetic import synthetic_character
    >>> src = synthetic_character()
    >>> tgt = src.mesh.with_vertices(src.mesh.V * [1.2, 1.0, 1.2])
    >>> r = transfer(src, tgt, cache=False)                               # doctest: +SKIP
    >>> r.character.skin.n_vertices == tgt.n_vertices                     # doctest: +SKIP
    True
    """
    return TransferPipeline(cache=cache, **params).run(source, target, landmarks, motion=motion,
                                                       correspondence=correspondence)
