"""Similarity alignment (thesis section 3.2): move the source onto the target by its landmarks.

``min_{s, R, t} sum_k w_k ||s R r_k^s + t - r_k^t||^2`` (``w_k`` the pairs' weights) in closed form (Horn, Hilden &
Negahdaripour 1988, orthonormal matrices), applied to the whole source.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import WorkbenchError
from ..geometry.similarity import Similarity, similarity
from ..model import Landmarks, Mesh
from .base import Stage

__all__ = ["AlignmentParams", "AlignmentResult", "Alignment"]


@dataclass(frozen=True)
class AlignmentParams:
    """Degrees of freedom of the alignment (all on by default; reflections off)."""

    scale: bool = True
    rotation: bool = True
    translation: bool = True
    reflection: bool = False


@dataclass(frozen=True, eq=False)
class AlignmentResult:
    """The aligned source.

    Attributes
    ----------
    aligned : Mesh
        The source moved by the similarity.
    transform : Similarity
        ``s``, ``R (3, 3)``, ``t (3,)``.
    residual : (K,) float64
        Distance of each aligned source landmark to its target landmark.
    residual_before : (K,) float64
        The same before alignment.
    seconds : float
    """

    aligned: Mesh
    transform: Similarity
    residual: np.ndarray
    residual_before: np.ndarray
    seconds: float = 0.0


class Alignment(Stage):
    """``Alignment(**params).run(source, target, landmarks)`` -> :class:`AlignmentResult`."""

    name = "alignment"
    version = 2
    Params = AlignmentParams

    @staticmethod
    def compute(p: AlignmentParams, source: Mesh, target: Mesh, landmarks: Landmarks) -> AlignmentResult:
        if len(landmarks) < 3:
            raise WorkbenchError(f"alignment: needs at least 3 landmark pairs, got {len(landmarks)}")
        rs, rt = landmarks.positions(source, target)
        T = similarity(rs, rt, scale=p.scale, rotation=p.rotation, translation=p.translation,
                       reflection=p.reflection, weights=landmarks.pair_weights())
        aligned = dataclasses.replace(source.with_vertices(T.apply(source.V)), name=f"aligned({source.name})")
        return AlignmentResult(aligned=aligned, transform=T,
                               residual=np.linalg.norm(T.apply(rs) - rt, axis=1),
                               residual_before=np.linalg.norm(rs - rt, axis=1))
