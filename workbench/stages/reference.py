"""Rest frames for the fitting, shaped by the landmarks (not in the thesis).

The fitting's smoothness measures each triangle's deformation gradient against a
reference mesh: its rest frames. The thesis measures them against the source as it
is, here the aligned source. Where the target's shape differs between landmarks
(a longer upper arm, a bigger head), a smooth map from those frames meets the target
surface only by sliding along it. The stiff schedule entries make such slides, and
the softer entries cannot undo them: every outer iteration the closest points and
the backward pairs anchor each vertex tangentially where it already is, and the
weak smoothness left moves it a little each time.

Measured (2026-12-22; the resampled tall heavy man of the correspondence
benchmark, true landmarks; mean / p95 error in % of the height):

- the aligned source's frames: 0.107 / 0.352. The left forearm ends 0.25 % of the
  height along the arm from its truth; the posed source (where the fit starts) had it
  at 0.35 %, the aligned one at 1.16 %;
- the fit started at the truth itself ends at 0.107 / 0.358, forearm slid as before;
  the same start with only the last, softest entry stays at 0.075 / 0.221. The slide
  comes from the stiff entries;
- the truth as the reference (an oracle): 0.053 / 0.158; half-way between truth and
  aligned source: 0.066 / 0.195.

So this stage builds a reference from the aligned source and the landmarks alone
(:mod:`workbench.geometry.landmark_deformation`):

- ``late`` (the last schedule entries, ``FittingParams.late_entries``): the aligned
  source deformed with the smoothest deformation gradients that carry its landmarks
  to their targets (:func:`~workbench.geometry.landmark_deformation.smooth_gradient_fit`).
  Any affine map is free there, so a part that grows keeps its shape.
- ``stiff`` (the other entries): the aligned source with every triangle scaled as in
  ``late`` (:func:`~workbench.geometry.landmark_deformation.scaled_poisson`), then
  moved by displacements that are biharmonic over the surface and take each
  landmark's offset at its handle vertex
  (:func:`~workbench.geometry.landmark_deformation.biharmonic_offsets`). Biharmonic
  displacements carry the stretch of a limb between its landmarks well, where
  interpolated gradients shorten it.

Measured on the benchmark's nine same-pose pairs with true landmarks, the mean error
fell on all nine and p95 on all nine: the resampled tall heavy man 0.107 / 0.352 ->
0.094 / 0.301, the resampled child 0.130 / 0.353 -> 0.127 / 0.352, the decimated
short thin woman 0.099 / 0.271 -> 0.090 / 0.247. On six pairs of three other shapes
the mean fell on five; the muscular man's resampled target rose, 0.138 / 0.529 ->
0.140 / 0.580 (his upper arms). ARCHITECTURE.md, "Rest frames shaped by the
landmarks", has every pair and the variants that lost.

The pipeline uses it wherever the fit of given landmarks (or of pairs refined from
them, not of provisional ones) would otherwise keep the aligned source's frames: on
targets in the source's pose, and where a posed source strains too much to be the
reference (:func:`workbench.pipeline.fitting_reference`). T-posed targets keep the
posed source's frames, and automatic landmarks the aligned source's
(``automatic_params()`` sets ``rest_frames="aligned"``): frames shaped by them would
carry their errors (the refit's median rose on three of nine pairs, the child's
other topology 0.171 -> 0.196 %).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import WorkbenchError
from ..geometry.landmark_deformation import biharmonic_offsets, face_scales, scaled_poisson, smooth_gradient_fit
from ..model import Landmarks, Mesh
from .base import Stage
from .fairing import landmark_matrix
from .posing import handle_vertices

__all__ = ["ReferenceParams", "ReferenceResult", "Reference"]


@dataclass(frozen=True)
class ReferenceParams:
    """Parameters of the landmark-shaped rest frames.

    Attributes
    ----------
    rest_frames : {"landmarks", "aligned"}
        ``landmarks`` (default): the fitting's rest frames from this stage, where the
        pipeline can use them (see the module docstring); ``aligned``: the aligned
        source's, as the thesis and the pipeline before 2026-12-22.
    rest_weight : float
        The landmark weight of :func:`~workbench.geometry.landmark_deformation.smooth_gradient_fit`
        (10, the fitting's ``mu3``). Measured on four benchmark pairs before the late
        frames were added: 1 was worse on all four; 100 raised the resampled tall heavy
        man's p95 0.306 -> 0.316 and lowered the other three's by 0.003-0.011.
    """

    rest_frames: str = "landmarks"
    rest_weight: float = 10.0

    def __post_init__(self):
        if self.rest_frames not in ("landmarks", "aligned"):
            raise WorkbenchError(f"reference: rest_frames must be 'landmarks' or 'aligned', got {self.rest_frames!r}")
        if not (np.isfinite(self.rest_weight) and self.rest_weight > 0):
            raise WorkbenchError(f"reference: rest_weight must be a positive number, got {self.rest_weight!r}")


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """The fitting's rest frames.

    Attributes
    ----------
    stiff : Mesh
        The source's topology: the rest frames of the stiff schedule entries.
    late : Mesh
        The same for the last ``late_entries``.
    seconds : float
    """

    stiff: Mesh
    late: Mesh
    seconds: float = 0.0


class Reference(Stage):
    """``Reference(**params).run(aligned_source, target, landmarks)`` -> :class:`ReferenceResult`."""

    name = "reference"
    version = 1
    Params = ReferenceParams

    @staticmethod
    def compute(p: ReferenceParams, source: Mesh, target: Mesh, landmarks: Landmarks) -> ReferenceResult:
        if len(landmarks) < 3:
            raise WorkbenchError(f"reference: needs at least 3 landmark pairs, got {len(landmarks)}")
        landmarks.check_on(source, target)
        if p.rest_frames == "aligned":
            return ReferenceResult(stiff=source, late=source)
        _, rt = landmarks.positions(source, target)
        smooth = smooth_gradient_fit(source.V, source.F, landmark_matrix(landmarks.source, source), rt,
                                     weight=p.rest_weight)
        grown = scaled_poisson(source.V, source.F, face_scales(source.V, smooth, source.F))
        handles, positions = handle_vertices(landmarks, source, target)
        stiff = grown + biharmonic_offsets(grown, source.F, handles, positions - grown[handles])
        for what, X in (("late", smooth), ("stiff", stiff)):
            if not np.all(np.isfinite(X)):
                raise WorkbenchError(f"reference: the {what} rest frames of {source.name or 'the source'} "
                                     "are not finite")
        name = source.name or "source"
        return ReferenceResult(stiff=dataclasses.replace(source.with_vertices(stiff), name=f"reference({name})"),
                               late=dataclasses.replace(source.with_vertices(smooth), name=f"smooth({name})"))
