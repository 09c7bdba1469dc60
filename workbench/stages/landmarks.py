"""Landmarks: corresponding surface points on a source and a target mesh (thesis ch. 3).

Three parts:

* **Files** (:func:`load_landmarks`, :func:`save_landmarks`, :func:`parse_landmarks`):
  the JSON format of DESIGN.md, read strictly.
* **Validation** (:func:`validate_landmarks`): every point on a face of its
  mesh, no point used twice, at least :data:`MIN_PAIRS` pairs (what the
  similarity alignment needs) and a warning under :data:`RECOMMENDED_PAIRS`
  (the thesis uses "at least 50").
* **Automatic landmarks** (:func:`auto_landmarks`): >= 50 pairs between two
  humanoid meshes of any shape, topology, scale, position and orientation,
  with no user input, and :func:`landmark_errors` to measure them against a
  known answer.

Landmark file
-------------
A JSON list of pairs, or an object ``{"pairs": [...], "meta": {...}}``::

    [
      {"source": {"vertex": 1203}, "target": {"face": 88, "barycentric": [0.2, 0.3, 0.5]}},
      ...
    ]

A pair may also carry ``"weight": w`` (a positive number, 1 when left out): how
much it counts against the others in every landmark term (:class:`~workbench.model.Landmarks`).
A point is ``{"vertex": i}`` (it becomes :meth:`SurfacePoint.at_vertex`) or
``{"face": f, "barycentric": [a, b, c]}`` (``a, b, c >= 0`` summing to 1 to
1e-6, the tolerance of :class:`~workbench.model.SurfacePoint`). Pairs are
numbered from 0, in file order, as the indices of :class:`Landmarks`; every
error names the file, the pair and the side (``source`` / ``target``). No
other keys are accepted: a misspelt key is an error, not silently ignored.
:func:`save_landmarks` always writes the ``face`` / ``barycentric`` form with
Python's shortest round-trip float repr, so a saved file loads back bit for bit.

Automatic landmarks: the method
-------------------------------
Everything is intrinsic (geodesic) or expressed in a body frame found on
each mesh, so scale, position and orientation do not matter; distances are
measured relative to ``sqrt(surface area)``.

1. **Geodesics**: Dijkstra (scipy) on the edge graph plus, for every edge,
   the segment joining the two opposite corners of its triangles. Measured
   on the 13380-vertex MakeHuman body against libigl's exact geodesics
   (1.1-1.6 s a source): plain edges overestimate by 2.7 % (median; 10 % at
   the 95th percentile), edges + diagonals by 1.0 % (4 % at p95) for 3 ms a
   source. libigl's heat method (``heat_geodesics_solve``, 4 ms a solve after
   a 0.1 s factorisation) failed at the default time step (errors of 5 dm on
   the legs for a source on the head) and was 0.4 dm off with a larger one.
2. **Extremities**: the five highest local maxima of the geodesic distance
   from the vertex nearest the area centroid, each the highest point within
   0.15 sqrt(area) of itself and at least 0.3 sqrt(area) from the others:
   head, two hands, two feet (middle fingertips, toe tips).
3. **Which is which**, without using the pose: the head is the tip with the
   smallest sum of geodesic distances to the other four, the hands are the
   two tips nearest the head, the feet the other two. The crotch is the
   middle of the low, flat part of the feet's bisector curve
   ``{d_left_foot = d_right_foot}``. Then the hand and foot tips are
   refined to the farthest point from the crotch near them, and the head top
   to the farthest point from hands and feet together.
4. **Body frame and chirality**: ``up`` = crotch -> head top; ``front`` =
   the direction the feet point (toe tip minus the centre of the shin's
   cross-section 30 % of the way up to the crotch, orthogonal to ``up``); ``left = up x front``. This is the
   anatomical convention (a person's left is ``up x forward`` in a
   right-handed frame: MakeHuman's +X for Y up, facing +Z), and it holds for
   any pose and orientation. A limb is left when its root (the upper arm,
   the thigh: 60 % / 50 % of the way from the tip to the crotch) lies on
   the ``left`` side of the crotch, so crossed arms do not swap. A mirror
   image of a body is again a body whose left is ``up x front``: its "left"
   hand is the mirror image of the original's right hand.
5. **Anatomical levels**: armpits (the point of the hand -> foot geodesic
   nearest the head); neck (the narrowest cross-section between shoulders
   and head, by convex-hull perimeter of the level sets of the distance from
   the crotch).
6. **Cross-sections**: the level sets of a geodesic distance field, far from
   its source, are rings around the limbs and trunk. Each landmark is the
   point of such a ring, at a relative level between two anatomical levels
   (e.g. 40 % of the way from a foot tip to the crotch, the field being the
   distance from the farther end), in a direction of the ring's plane given
   by the body frame (front, back, sides, and angles between); the chest
   front and back come from the sagittal midline curve
   ``{d_LH + d_LF = d_RH + d_RF}``. A ring point lies on a triangle edge
   crossing, so it is an exact ``(face, barycentric)`` point.
7. **Choosing n**: the same candidate pool is computed on both meshes, and
   ``n`` pairs are taken by farthest-point sampling on the source, after the
   six named anchors. The ``seed`` shifts the levels and angles of the pool
   (``numpy.random.default_rng(seed)``), so different seeds give different,
   equally valid sets (useful for leave-out checks).
8. **Weights**: the two hand tips get weight 10, every other pair 1
   (:class:`~workbench.model.Landmarks` ``weights``). A middle fingertip is
   the surest point found (0.0-0.1 % of the height off on every benchmark
   pair; foot tips are up to 2 % off on a toeless topology, the head top up
   to 2.2 %, points on cross-sections 0.2-2 %). Measured on twelve pairs
   (automatic landmarks, the fit's mean error): the tall heavy man 0.197 ->
   0.118 % and 0.152 -> 0.123 %, the muscular man 0.256 -> 0.165 % and
   0.286 -> 0.155 %; the women and the child by -0.024 to +0.008 points
   (with ``seed=1``: the tall man 0.188 -> 0.115 % and 0.141 -> 0.123 %, the
   short thin woman 0.189 -> 0.209 % and 0.218 -> 0.224 %).

Meshes with several components: only the one of largest area is used
(logged); coincident vertices (seams) are welded for the geodesics;
zero-area faces are harmless.

Measured quality
----------------
Error of the target points against the true correspondence, ``n = 60``,
seed 0, in % of body height (``tests/test_landmarks.py`` keeps the limits):

=====================================  ========  ======  =====  =====
source -> target                       vertices  mean    p95    max
=====================================  ========  ======  =====  =====
Shape() -> tall_heavy_man              13380     0.67    1.89   2.12
Shape() -> child                       13380     0.71    1.85   2.23
Shape() -> slim_woman                  13380     0.56    1.09   1.54
Shape() -> old_heavy_short_woman       13380     1.09    2.48   2.56
Shape() -> muscular_man                13380     0.70    1.51   2.16
raw base -> notoes                     12272     0.37    1.06   1.90
raw base -> notoes_collapse10pc        1229      0.62    1.46   2.07
raw base -> notoes_collapse3pc         369       0.91    2.23   2.53
Shape() -> notoes_collapse10pc         1229      1.07    2.24   2.75
Shape() -> slim_woman, walking         13380     0.88    2.07   2.59
Shape() -> slim_woman, deep squat      13380     3.08    6.56   7.29
=====================================  ========  ======  =====  =====

Truth: a shape variant's own vertices (same topology); for the other
topologies (which have the raw base mesh's shape) the closest target point
to the source point placed on the raw base mesh. Scaling the source's
bounding box onto the target's and taking closest points gives 1.5 / 2.3 /
0.6 % (tall man, child, slim woman) and 5.5 % on the walking pose. Results
do not change (to 1e-9) under rotation, scaling and translation of a mesh.
Time: 0.43 s for two 13380-vertex bodies (2 cores), 1.0 s with a
53514-vertex target.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial import QhullError

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Landmarks, Mesh, SurfacePoint

__all__ = [
    "MIN_PAIRS", "RECOMMENDED_PAIRS", "FewLandmarksWarning",
    "load_landmarks", "save_landmarks", "parse_landmarks", "format_landmarks", "validate_landmarks",
    "BodyParts", "find_body_parts", "AutoLandmarks", "auto_landmarks", "auto_landmarks_detailed",
    "resolve_landmarks", "LandmarkErrors", "landmark_errors", "true_target_positions",
]

logger = logging.getLogger(__name__)

MIN_PAIRS = 3
"""Fewest pairs accepted: a similarity transform needs 3 non-collinear points."""

RECOMMENDED_PAIRS = 50
"""The thesis' "at least 50" landmark pairs; fewer gives a :class:`FewLandmarksWarning`."""

_BARY_NEG_TOL = 1e-9     # as SurfacePoint
_BARY_SUM_TOL = 1e-6     # as SurfacePoint
_DUPLICATE_TOL = 1e-9    # relative to the mesh's bounding-box diagonal


class FewLandmarksWarning(UserWarning):
    """Fewer landmark pairs than the thesis' recommended :data:`RECOMMENDED_PAIRS`."""


# =========================================================================== files
def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _as_float(x) -> float:
    """A JSON number as a float: inf for an integer beyond the float range, nan for a non-number."""
    if not _is_number(x):
        return math.nan
    try:
        return float(x)
    except OverflowError:
        return math.inf


def _short(value, limit: int = 60) -> str:
    """A repr cut to `limit` characters (for messages about user values)."""
    try:
        text = repr(value)
    except ValueError:                      # an integer with more digits than Python prints
        return f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _parse_point(obj, mesh: Mesh, path, where: str) -> SurfacePoint:
    def fail(msg):
        return WorkbenchError(msg, path=path, where=where)

    shape_hint = "expected {'vertex': i} or {'face': f, 'barycentric': [a, b, c]}"
    if not isinstance(obj, dict):
        raise fail(f"{shape_hint}, got {type(obj).__name__}")
    keys = set(obj)
    if "vertex" in keys:
        if keys != {"vertex"}:
            extra = sorted(keys - {"vertex"}, key=str)
            raise fail(f"a vertex point takes only the key 'vertex', got also {extra}")
        v = obj["vertex"]
        if not _is_int(v):
            raise fail(f"vertex: expected an integer, got {_short(v)}")
        if not 0 <= v < mesh.n_vertices:
            raise fail(f"vertex {_short(v)} does not exist (the mesh has {mesh.n_vertices} vertices)")
        try:
            return SurfacePoint.at_vertex(mesh, v)
        except WorkbenchError:
            raise fail(f"vertex {v} is on no face of the mesh") from None
    if "face" in keys or "barycentric" in keys:
        for k in ("face", "barycentric"):
            if k not in keys:
                raise fail(f"missing key {k!r} ({shape_hint})")
        if keys != {"face", "barycentric"}:
            extra = sorted(keys - {"face", "barycentric"}, key=str)
            raise fail(f"unknown key(s) {extra} ({shape_hint})")
        f, b = obj["face"], obj["barycentric"]
        if not _is_int(f):
            raise fail(f"face: expected an integer, got {_short(f)}")
        if not 0 <= f < mesh.n_faces:
            raise fail(f"face {_short(f)} out of range (the mesh has {mesh.n_faces} faces)")
        if not isinstance(b, list) or len(b) != 3 or not all(_is_number(x) for x in b):
            raise fail(f"barycentric: expected a list of 3 numbers, got {_short(b)}")
        bf = [_as_float(x) for x in b]
        if not all(math.isfinite(x) for x in bf):
            raise fail(f"barycentric: expected finite numbers, got {_short(b)}")
        if min(bf) < -_BARY_NEG_TOL:
            raise fail(f"barycentric: expected values >= 0, got {_short(b)}")
        total = math.fsum(bf)
        if abs(total - 1.0) > _BARY_SUM_TOL:
            raise fail(f"barycentric: expected values summing to 1, got {_short(b)} (sum {total:.9g})")
        return SurfacePoint(f, np.array(bf))
    raise fail(f"{shape_hint}, got keys {sorted(keys, key=str)}")


def parse_landmarks(obj, source_mesh: Mesh, target_mesh: Mesh, *, path=None) -> Landmarks:
    """Landmarks from an already decoded JSON value (the file format of this module).

    Parameters
    ----------
    obj : list or dict
        A list of ``{"source": P, "target": P}`` pairs, or
        ``{"pairs": [...], "meta": {...}}`` (``meta`` optional, any JSON object).
    source_mesh, target_mesh : Mesh
        The meshes the points lie on; indices are checked against them.
    path : str or PathLike, optional, keyword-only
        Named in error messages.

    Returns
    -------
    Landmarks
        Pair ``k`` is the file's ``k``-th entry, checked by :func:`validate_landmarks`.

    Raises
    ------
    WorkbenchError
        Naming the pair (from 0) and side on any bad entry.

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2], [0, 3, 1], [0, 2, 3]])
    >>> pairs = [{"source": {"vertex": i}, "target": {"vertex": i}} for i in range(3)]
    >>> import warnings
    >>> with warnings.catch_warnings():          # 3 pairs: fewer than the recommended 50
    ...     warnings.simplefilter("ignore", FewLandmarksWarning)
    ...     lm = parse_landmarks(pairs, m, m)
    >>> len(lm), lm.source[1].position(m).tolist()
    (3, [1.0, 0.0, 0.0])
    """
    for name, mesh in (("source_mesh", source_mesh), ("target_mesh", target_mesh)):
        if not isinstance(mesh, Mesh):
            raise WorkbenchError(f"parse_landmarks: {name}: expected a Mesh, got {type(mesh).__name__}")
    top = "expected a list of pairs or an object {'pairs': [...], 'meta': {...}}"
    if isinstance(obj, dict):
        unknown = sorted(set(obj) - {"pairs", "meta"}, key=str)
        if unknown:
            raise WorkbenchError(f"unknown top-level key(s) {unknown} ({top})", path=path)
        if "pairs" not in obj:
            raise WorkbenchError(f"missing key 'pairs' ({top})", path=path)
        if "meta" in obj and not isinstance(obj["meta"], dict):
            raise WorkbenchError(f"'meta' must be an object, got {type(obj['meta']).__name__}", path=path)
        pairs = obj["pairs"]
        if not isinstance(pairs, list):
            raise WorkbenchError(f"'pairs' must be a list, got {type(pairs).__name__}", path=path)
    elif isinstance(obj, list):
        pairs = obj
    else:
        raise WorkbenchError(f"{top}, got {type(obj).__name__}", path=path)
    src, tgt, weights = [], [], []
    for k, pair in enumerate(pairs):
        where = f"pair {k}"
        if not isinstance(pair, dict):
            raise WorkbenchError(f"expected an object {{'source': ..., 'target': ...}}, "
                                 f"got {type(pair).__name__}", path=path, where=where)
        for key in ("source", "target"):
            if key not in pair:
                raise WorkbenchError(f"missing key {key!r}", path=path, where=where)
        unknown = sorted(set(pair) - {"source", "target", "weight"}, key=str)
        if unknown:
            raise WorkbenchError(f"unknown key(s) {unknown} (expected 'source', 'target' and optionally "
                                 "'weight')", path=path, where=where)
        src.append(_parse_point(pair["source"], source_mesh, path, f"{where}: source"))
        tgt.append(_parse_point(pair["target"], target_mesh, path, f"{where}: target"))
        w = pair.get("weight", 1.0)
        wf = _as_float(w)
        if not (math.isfinite(wf) and wf > 0):
            raise WorkbenchError(f"weight: expected a positive number, got {_short(w)}", path=path, where=where)
        weights.append(wf)
    landmarks = Landmarks(src, tgt, weights=weights if any("weight" in p for p in pairs) else None)
    validate_landmarks(landmarks, source_mesh, target_mesh, path=path)
    return landmarks


def load_landmarks(path, source_mesh: Mesh, target_mesh: Mesh) -> Landmarks:
    """Read a landmark file (JSON, format in the module docstring).

    Parameters
    ----------
    path : str or PathLike
        The file (UTF-8 JSON).
    source_mesh, target_mesh : Mesh
        The meshes the pairs refer to.

    Returns
    -------
    Landmarks
        Vertex points become :meth:`SurfacePoint.at_vertex` (first face using
        the vertex); the rest keep their face and barycentric coordinates.

    Raises
    ------
    WorkbenchError
        If the file is missing or not UTF-8, the JSON is malformed (line and
        column named), or any pair is invalid (see :func:`parse_landmarks`
        and :func:`validate_landmarks`).

    Warns
    -----
    FewLandmarksWarning
        Under :data:`RECOMMENDED_PAIRS` pairs (also logged).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise WorkbenchError("no such file", path=path) from None
    except IsADirectoryError:
        raise WorkbenchError("is a directory, expected a landmark file", path=path) from None
    except UnicodeDecodeError as exc:
        raise WorkbenchError(f"not UTF-8 text (byte {exc.start})", path=path) from None
    except OSError as exc:
        raise WorkbenchError(f"cannot read ({exc.strerror or exc})", path=path) from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorkbenchError(f"malformed JSON: {exc.msg}", path=path,
                             where=f"line {exc.lineno}, column {exc.colno}") from None
    except RecursionError:
        raise WorkbenchError("malformed JSON: nested too deeply", path=path) from None
    except ValueError as exc:                       # e.g. an integer with too many digits
        raise WorkbenchError(f"malformed JSON: {exc}", path=path) from None
    return parse_landmarks(obj, source_mesh, target_mesh, path=path)


def _point_json(p: SurfacePoint) -> dict:
    return {"face": int(p.face), "barycentric": [float(x) for x in p.barycentric]}


def format_landmarks(landmarks: Landmarks, *, meta: dict | None = None) -> str:
    """The text :func:`save_landmarks` writes: one pair per line, exact floats.

    Parameters
    ----------
    landmarks : Landmarks
    meta : dict, optional, keyword-only
        Any JSON-serialisable object; if given the file is
        ``{"pairs": [...], "meta": meta}``, else a plain list of pairs.

    Returns
    -------
    str
    """
    if not isinstance(landmarks, Landmarks):
        raise WorkbenchError(f"format_landmarks: expected Landmarks, got {type(landmarks).__name__}")
    w = landmarks.weights
    lines = [json.dumps({"source": _point_json(a), "target": _point_json(b)}
                        | ({} if w is None else {"weight": float(w[k])}), allow_nan=False)
             for k, (a, b) in enumerate(zip(landmarks.source, landmarks.target))]
    body = "[\n" + ",\n".join("  " + ln for ln in lines) + ("\n]" if lines else "]")
    if meta is None:
        return body + "\n"
    if not isinstance(meta, dict):
        raise WorkbenchError(f"save_landmarks: meta must be a dict, got {type(meta).__name__}")
    try:
        meta_text = json.dumps(meta, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise WorkbenchError(f"save_landmarks: meta is not JSON-serialisable ({exc})") from None
    return '{"meta": ' + meta_text + ',\n "pairs": ' + body.replace("\n", "\n ") + "}\n"


def save_landmarks(path, landmarks: Landmarks, *, meta: dict | None = None) -> Path:
    """Write landmarks as JSON, atomically (temporary file, then rename).

    Every point is written as ``{"face": f, "barycentric": [a, b, c]}`` with
    the shortest float repr that reads back to the same float64, so
    :func:`load_landmarks` returns the same faces and bit-identical
    barycentric coordinates.

    Parameters
    ----------
    path : str or PathLike
    landmarks : Landmarks
    meta : dict, optional, keyword-only
        Stored under ``"meta"`` (e.g. how the pairs were made).

    Returns
    -------
    Path
        `path`.
    """
    text = format_landmarks(landmarks, meta=meta)
    path = Path(path)
    with atomic_write(path) as fh:
        fh.write(text)
    return path


# ====================================================================== validation
def _positions(points, mesh: Mesh) -> np.ndarray:
    f = np.array([p.face for p in points], dtype=np.int64)
    b = np.array([p.barycentric for p in points], dtype=np.float64).reshape(-1, 3)
    return np.einsum("ki,kij->kj", b, mesh.V[mesh.F[f]])


def validate_landmarks(landmarks: Landmarks, source_mesh: Mesh, target_mesh: Mesh, *,
                       path=None) -> None:
    """Check landmarks built in memory (or read from a file) against their meshes.

    Rules: every point's face exists on its mesh (barycentric coordinates are
    checked by :class:`SurfacePoint` itself); no source point and no target
    point appears twice (compared by position, to 1e-9 of the mesh's
    bounding-box diagonal, so a vertex given once as ``{"vertex": i}`` and
    once as a face corner is a duplicate); at least :data:`MIN_PAIRS` pairs,
    the minimum for a similarity alignment (Horn 1988 needs three
    non-collinear points); fewer than :data:`RECOMMENDED_PAIRS` (the
    thesis' 50) gives a logged :class:`FewLandmarksWarning`.

    Parameters
    ----------
    landmarks : Landmarks
    source_mesh, target_mesh : Mesh
    path : str or PathLike, optional, keyword-only
        The file the landmarks came from, named in messages.

    Raises
    ------
    WorkbenchError
        Naming the pair (from 0) and side.
    """
    if not isinstance(landmarks, Landmarks):
        raise WorkbenchError(f"expected Landmarks, got {type(landmarks).__name__}", path=path)
    for name, mesh in (("source", source_mesh), ("target", target_mesh)):
        if not isinstance(mesh, Mesh):
            raise WorkbenchError(f"{name} mesh: expected a Mesh, got {type(mesh).__name__}", path=path)
    K = len(landmarks)
    if K < MIN_PAIRS:
        raise WorkbenchError(f"{K} landmark pair{'s' if K != 1 else ''}: need at least "
                             f"{MIN_PAIRS} pairs for alignment", path=path)
    for side, points, mesh in (("source", landmarks.source, source_mesh),
                               ("target", landmarks.target, target_mesh)):
        for k, p in enumerate(points):
            if p.face >= mesh.n_faces:
                raise WorkbenchError(f"face {p.face} out of range (the mesh has {mesh.n_faces} faces)",
                                     path=path, where=f"pair {k}: {side}")
    for side, points, mesh in (("source", landmarks.source, source_mesh),
                               ("target", landmarks.target, target_mesh)):
        P = _positions(points, mesh)
        diag = float(np.linalg.norm(np.ptp(mesh.V, axis=0))) or 1.0
        close = cKDTree(P).query_pairs(_DUPLICATE_TOL * diag, output_type="ndarray")
        if len(close):
            close = np.sort(close, axis=1)
            i, j = close[np.lexsort((close[:, 0], close[:, 1]))][0]
            raise WorkbenchError(f"the same {side} point as pair {int(i)} (duplicate pairs are not allowed)",
                                 path=path, where=f"pair {int(j)}: {side}")
    if K < RECOMMENDED_PAIRS:
        msg = (f"{K} landmark pairs: the thesis uses at least {RECOMMENDED_PAIRS}; "
               "the fit may be poorly constrained")
        if path is not None:
            msg = f"{os.fspath(path)}: {msg}"
        logger.warning(msg)
        warnings.warn(msg, FewLandmarksWarning, stacklevel=2)


# ================================================================ surface geodesics
class _Surface:
    """The largest component of a mesh, welded, with a geodesic graph and cached distance fields.

    ``V (n, 3)``, ``F (m, 3)`` are the welded component's; ``face_ids (m,)``
    maps its faces back to the input mesh's face indices.
    """

    def __init__(self, mesh: Mesh, what: str):
        V0, F0 = mesh.V, mesh.F
        diag = float(np.linalg.norm(np.ptp(V0, axis=0)))
        if not np.isfinite(diag) or diag <= 0:
            raise WorkbenchError(f"{what}: the mesh has no extent")
        # weld coincident vertices (seams), for the graph only
        rep = np.arange(len(V0))
        pairs = cKDTree(V0).query_pairs(1e-9 * diag, output_type="ndarray")
        if len(pairs):
            G = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(V0),) * 2)
            _, lab = connected_components(G, directed=False)
            first = np.full(lab.max() + 1, len(V0))
            np.minimum.at(first, lab, np.arange(len(V0)))
            rep = first[lab]
            logger.info("%s: welded %d coincident vertices for the geodesics", what,
                        int(np.count_nonzero(rep != np.arange(len(V0)))))
        F = rep[F0]
        keep = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
        face_ids = np.flatnonzero(keep)
        F = F[keep]
        if len(F) == 0:
            raise WorkbenchError(f"{what}: every face is degenerate")
        # the component of largest area
        n0 = len(V0)
        adj = sp.coo_matrix((np.ones(3 * len(F)), (F.ravel(), np.roll(F, 1, axis=1).ravel())), shape=(n0, n0))
        _, lab = connected_components(adj, directed=False)
        area = 0.5 * np.linalg.norm(np.cross(V0[F[:, 1]] - V0[F[:, 0]], V0[F[:, 2]] - V0[F[:, 0]]), axis=1)
        comp_area = np.bincount(lab[F[:, 0]], weights=area, minlength=lab.max() + 1)
        main = int(np.argmax(comp_area))
        infaces = lab[F[:, 0]] == main
        n_comp = int(np.count_nonzero(comp_area > 0))
        if n_comp > 1:
            logger.info("%s: %d components, landmarks use the largest (%.1f %% of the area)",
                        what, n_comp, 100 * comp_area[main] / comp_area.sum())
        F, face_ids, area = F[infaces], face_ids[infaces], area[infaces]
        used = np.unique(F)
        remap = np.full(n0, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        self.V = np.ascontiguousarray(V0[used])
        self.F = np.ascontiguousarray(remap[F])
        self.face_ids = face_ids
        self.area = area
        self.scale = float(np.sqrt(area.sum()))
        if not self.scale > 0:
            raise WorkbenchError(f"{what}: the mesh has zero area")
        self.what = what
        self._build_graph()
        self._dist: dict = {}

    def _build_graph(self):
        """Edges plus, across every edge shared by two faces, the segment joining their far corners.

        The extra segments shorten the graph metric towards the surface
        metric (1 % longer than exact geodesics instead of 2.7 %, median,
        on the MakeHuman body). A non-manifold edge gets one such segment.
        """
        V, F = self.V, self.F
        n = len(V)
        i = F.ravel()
        j = np.roll(F, -1, axis=1).ravel()                 # edge corner -> next corner
        opp = np.roll(F, -2, axis=1).ravel()               # the corner opposite that edge
        key = np.minimum(i, j) * n + np.maximum(i, j)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        same = np.flatnonzero(ks[1:] == ks[:-1])           # consecutive half-edges of one edge
        same = same[(same + 2 >= len(ks)) | (ks[np.minimum(same + 2, len(ks) - 1)] != ks[same])]
        a, b = opp[order[same]], opp[order[same + 1]]
        a, b = a[a != b], b[a != b]
        allkeys = np.unique(np.r_[key, np.minimum(a, b) * n + np.maximum(a, b)])
        rows, cols = allkeys // n, allkeys % n
        w = np.linalg.norm(V[rows] - V[cols], axis=1) + 1e-12 * self.scale   # no zero weights
        self._rows, self._cols, self._w = rows, cols, w
        G = sp.coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
        self.G = (G + G.T).tocsr()

    # distance fields ---------------------------------------------------------
    def dist(self, v: int) -> np.ndarray:
        """``(n,)`` geodesic distance from vertex `v`."""
        key = ("v", int(v))
        if key not in self._dist:
            d, p = dijkstra(self.G, directed=False, indices=int(v), return_predecessors=True)
            self._dist[key] = (d, p)
        return self._dist[key][0]

    def dist_point(self, face: int, bary: np.ndarray) -> np.ndarray:
        """``(n,)`` geodesic distance from a point inside `face` (a virtual source node)."""
        key = ("p", int(face), tuple(np.round(bary, 12)))
        if key not in self._dist:
            n = len(self.V)
            corners = self.F[face]
            x = bary @ self.V[corners]
            w = np.linalg.norm(self.V[corners] - x, axis=1) + 1e-12 * self.scale
            rows = np.r_[self._rows, np.full(3, n)]
            cols = np.r_[self._cols, corners]
            G = sp.coo_matrix((np.r_[self._w, w], (rows, cols)), shape=(n + 1, n + 1)).tocsr()
            d = dijkstra(G + G.T, directed=False, indices=n)[:n]
            self._dist[key] = (d, None)
        return self._dist[key][0]

    def path(self, a: int, b: int) -> np.ndarray:
        """``(k,) int64``: the vertices of the shortest graph path from `a` to `b`."""
        self.dist(a)
        pred = self._dist[("v", int(a))][1]
        out = [int(b)]
        while out[-1] != int(a):
            nxt = int(pred[out[-1]])
            if nxt < 0:
                raise WorkbenchError(f"{self.what}: no path between vertices {a} and {b}")
            out.append(nxt)
        return np.array(out[::-1], dtype=np.int64)

    def path_point(self, path: np.ndarray, frac: float) -> int:
        """The vertex of `path` nearest to the fraction `frac` of its length."""
        P = self.V[path]
        L = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        return int(path[np.argmin(np.abs(L - frac * L[-1]))])

    def vertex_point(self, v: int) -> tuple:
        f, k = np.argwhere(self.F == int(v))[0]
        b = np.zeros(3)
        b[k] = 1.0
        return int(f), b

    def position(self, face: int, bary: np.ndarray) -> np.ndarray:
        return bary @ self.V[self.F[face]]

    # level sets --------------------------------------------------------------
    def level_set(self, u: np.ndarray, t: float):
        """The curve ``u = t`` (u linear on each face).

        Returns
        -------
        segs : (s, 2, 3) float64
            One segment per crossed face, its ends on two edges.
        faces : (s,) int64
            The face of each segment.
        bars : (s, 2, 3) float64
            Each end's barycentric coordinates in that face.
        labels : (s,) int64
            Connected component of each segment.
        """
        F = self.F
        above = u[F] >= t
        cnt = above.sum(axis=1)
        faces = np.flatnonzero((cnt == 1) | (cnt == 2))
        if len(faces) == 0:
            z = np.zeros((0, 2, 3))
            return z, np.zeros(0, dtype=np.int64), z, np.zeros(0, dtype=np.int64)
        A = above[faces]
        cross = A != np.roll(A, -1, axis=1)          # edge e joins corners e and e+1
        e = np.sort(np.argsort(~cross, axis=1, kind="stable")[:, :2], axis=1)   # the two crossed edges
        s_idx = np.arange(len(faces))[:, None]
        ci, cj = e, (e + 1) % 3
        vi, vj = F[faces][s_idx, ci], F[faces][s_idx, cj]
        ui, uj = u[vi], u[vj]
        s = np.clip((t - ui) / (uj - ui), 0.0, 1.0)
        segs = self.V[vi] * (1 - s)[..., None] + self.V[vj] * s[..., None]
        bars = np.zeros((len(faces), 2, 3))
        np.put_along_axis(bars, ci[..., None], (1 - s)[..., None], axis=2)
        bars[s_idx, np.arange(2)[None, :], cj] += s
        n = len(self.V)
        ekey = np.minimum(vi, vj) * n + np.maximum(vi, vj)
        uniq, inv = np.unique(ekey.ravel(), return_inverse=True)
        inv = inv.reshape(-1, 2)
        M = sp.coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(len(uniq),) * 2)
        _, lab = connected_components(M, directed=False)
        return segs, faces, bars, lab[inv[:, 0]]

    def ring(self, u: np.ndarray, t: float, near: int):
        """The component of ``u = t`` nearest to vertex `near`: ``(segs, faces, bars)``."""
        segs, faces, bars, lab = self.level_set(u, t)
        if len(segs) == 0:
            return None
        k = int(np.argmin(np.linalg.norm(segs.mean(axis=1) - self.V[near], axis=1)))
        sel = lab == lab[k]
        return segs[sel], faces[sel], bars[sel]

    def ring_on_path(self, u: np.ndarray, t: float, path: np.ndarray):
        """The ring ``u = t`` through the place where `path` crosses it; also the path index."""
        f = u[path]
        k = np.flatnonzero((f[:-1] - t) * (f[1:] - t) <= 0)
        k = int(k[0]) if len(k) else int(np.argmin(np.abs(f - t)))
        return self.ring(u, t, int(path[k])), k


def _ring_frame(segs: np.ndarray):
    """Centre ``(3,)``, unit normal ``(3,)`` (least-variance axis) and length of a ring."""
    mid = segs.mean(axis=1)
    L = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    wsum = L.sum()
    if wsum <= 0:
        return None
    c = (L[:, None] * mid).sum(axis=0) / wsum
    X = mid - c
    C = np.einsum("k,ki,kj->ij", L, X, X)
    _, U = np.linalg.eigh(C)
    return c, U[:, 0], float(wsum)


def _hull_perimeter(segs: np.ndarray, c: np.ndarray, n: np.ndarray) -> float:
    """Perimeter of the convex hull of a ring projected on its plane (ignores ears and folds)."""
    e1 = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    P = segs.reshape(-1, 3) - c
    Q = np.c_[P @ e1, P @ e2]
    try:
        return float(ConvexHull(Q).area)     # for 2-D input, .area is the perimeter
    except (QhullError, ValueError):
        return 0.0


def _ray_pick(segs, faces, bars, c, n, ref, theta):
    """The ring point hit by the ray from `c` at angle `theta` from `ref` around axis `n`.

    The farthest hit if several. Returns ``(face, bary)`` or None.
    """
    e1 = ref - (ref @ n) * n
    norm = np.linalg.norm(e1)
    if norm < 1e-9:
        return None
    e1 /= norm
    e2 = np.cross(n, e1)
    d = np.cos(theta) * e1 + np.sin(theta) * e2
    side = np.cross(n, d)
    P = segs - c
    x, y = P @ d, P @ side
    y0, y1 = y[:, 0], y[:, 1]
    hit = (y0 * y1 <= 0) & (y0 != y1)
    lam = np.where(hit, y0 / np.where(y0 != y1, y0 - y1, 1.0), 0.0)
    xs = x[:, 0] + lam * (x[:, 1] - x[:, 0])
    hit &= xs > 0
    if not hit.any():
        return None
    k = int(np.flatnonzero(hit)[np.argmax(xs[hit])])
    lk = float(np.clip(lam[k], 0.0, 1.0))
    return int(faces[k]), bars[k, 0] * (1 - lk) + bars[k, 1] * lk


def _crossings(surf: _Surface, segs, faces, bars, phi: np.ndarray, value: float):
    """Points of a curve where a vertex field (linear on faces) equals `value`: list of (face, bary)."""
    vals = phi[surf.F[faces]]                           # (s, 3)
    f0 = np.einsum("ki,ki->k", bars[:, 0], vals)
    f1 = np.einsum("ki,ki->k", bars[:, 1], vals)
    hit = ((f0 - value) * (f1 - value) <= 0) & (f0 != f1)
    out = []
    for k in np.flatnonzero(hit):
        lam = float(np.clip((value - f0[k]) / (f1[k] - f0[k]), 0.0, 1.0))
        out.append((int(faces[k]), bars[k, 0] * (1 - lam) + bars[k, 1] * lam))
    return out


# ===================================================================== body parts
_EXTREMITY_RADIUS = 0.30     # x sqrt(area): tips closer than this are one tip
_REFINE_RADIUS = 0.15        # x sqrt(area): where a tip is refined
_CROTCH_SEARCH = 0.10        # x sqrt(area): the crotch is looked for this close to the first guess
_CROTCH_BAND = 0.03          # x (crotch -> head): the flat bottom of the midline curve


@dataclass(frozen=True, eq=False)
class BodyParts:
    """Anatomical anchors and the body frame found on a humanoid mesh by :func:`find_body_parts`.

    Attributes
    ----------
    head_top, left_hand, right_hand, left_foot, right_foot, crotch : SurfacePoint
        On the input mesh (face indices of the input mesh). Hands and feet
        are the tips (middle finger, toes).
    left_armpit, right_armpit : SurfacePoint
        The point of the hand -> foot geodesic nearest the head.
    up, front, left : (3,) float64
        Orthonormal, right-handed (``left = up x front``): crotch -> head,
        the direction the feet point, and the body's anatomical left.
    height : float
        Distance crotch -> head top plus crotch -> the lower foot tip, a size
        for relative tolerances (not the standing height).
    """

    head_top: SurfacePoint
    left_hand: SurfacePoint
    right_hand: SurfacePoint
    left_foot: SurfacePoint
    right_foot: SurfacePoint
    crotch: SurfacePoint
    left_armpit: SurfacePoint
    right_armpit: SurfacePoint
    up: np.ndarray
    front: np.ndarray
    left: np.ndarray
    height: float

    def positions(self, mesh: Mesh) -> dict:
        """``{name: (3,) float64}`` of the point attributes on `mesh`."""
        names = ("head_top", "left_hand", "right_hand", "left_foot", "right_foot", "crotch",
                 "left_armpit", "right_armpit")
        return {k: getattr(self, k).position(mesh) for k in names}


class _Body:
    """Anchors of one mesh in its :class:`_Surface` numbering (vertex ids, points, fields)."""

    def __init__(self, surf: _Surface):
        self.surf = s = surf
        V = s.V
        what = s.what
        # 1. five tips: the highest local maxima of the distance from the vertex nearest the centroid
        cen = (s.area[:, None] * V[s.F].mean(axis=1)).sum(axis=0) / s.area.sum()
        c0 = int(np.argmin(np.linalg.norm(V - cen, axis=1)))
        d0 = s.dist(c0)
        tips = self._tips(d0)
        # 2. head: least total distance to the other tips; hands: the two tips nearest the head
        D = np.array([[s.dist(a)[b] for b in tips] for a in tips])
        h = int(np.argmin(D.sum(axis=1)))
        rest = sorted((i for i in range(5) if i != h), key=lambda i: D[h, i])
        hands, feet = [tips[i] for i in rest[:2]], [tips[i] for i in rest[2:]]
        if not D[h, rest[:2]].max() < D[h, rest[2:]].min():
            raise WorkbenchError(f"{what}: cannot tell hands from feet (not a standing humanoid?)")
        # 3. crotch: first guess = middle of the foot-to-foot geodesic
        p = s.path(feet[0], feet[1])
        c_guess = int(p[np.argmin(np.abs(s.dist(feet[0])[p] - s.dist(feet[1])[p]))])
        region = s.dist(tips[h]) < _REFINE_RADIUS * s.scale
        total = sum(s.dist(v) for v in hands + feet)
        head = int(np.flatnonzero(region)[np.argmax(total[region])])
        up = V[head] - V[c_guess]
        up /= np.linalg.norm(up)
        ring = s.ring(s.dist(feet[0]) - s.dist(feet[1]), 0.0, c_guess)
        if ring is None:
            raise WorkbenchError(f"{what}: no midline between the feet")
        segs, faces, bars = ring
        mid = segs.mean(axis=1)
        near = np.linalg.norm(mid - V[c_guess], axis=1) < _CROTCH_SEARCH * s.scale
        if not near.any():
            near = np.ones(len(mid), dtype=bool)
        hgt = mid @ up
        span = np.linalg.norm(V[head] - V[c_guess])
        low = near & (hgt < hgt[near].min() + _CROTCH_BAND * span)
        k = np.flatnonzero(low)[np.argmin(np.linalg.norm(mid[low] - mid[low].mean(axis=0), axis=1))]
        self.crotch = (int(faces[k]), bars[k].mean(axis=0))
        dC = s.dist_point(*self.crotch)
        self.dC = dC
        crotch_x = s.position(*self.crotch)

        def refine(v):
            reg = s.dist(v) < _REFINE_RADIUS * s.scale
            return int(np.flatnonzero(reg)[np.argmax(dC[reg])])

        hands = [refine(v) for v in hands]
        feet = [refine(v) for v in feet]
        self.head = head
        # 4. frame: up = crotch -> head; front = where the toes point; left = up x front
        up = V[head] - crotch_x
        up /= np.linalg.norm(up)
        fwd = []
        c_vertex = int(s.F[self.crotch[0]][np.argmax(self.crotch[1])])
        for f in feet:
            df = s.dist(f)
            q = s.path_point(s.path(f, c_vertex), 0.3)
            r = s.ring(df, df[q], q)
            fr = None if r is None else _ring_frame(r[0])
            if fr is None:
                raise WorkbenchError(f"{what}: no cross-section above the foot")
            v = V[f] - fr[0]
            fwd.append(v - (v @ up) * up)
        front = np.mean(fwd, axis=0)
        front -= (front @ up) * up
        if np.linalg.norm(front) < 1e-9 * s.scale:
            raise WorkbenchError(f"{what}: cannot tell front from back (the feet do not point anywhere)")
        front /= np.linalg.norm(front)
        left = np.cross(up, front)
        self.up, self.front, self.left = up, front, left

        # chirality: the side of each limb's root, not of its tip
        def side(v, frac):
            return (V[s.path_point(s.path(v, c_vertex), frac)] - crotch_x) @ left

        hands.sort(key=lambda v: -side(v, 0.6))
        feet.sort(key=lambda v: -side(v, 0.5))
        self.lhand, self.rhand = hands
        self.lfoot, self.rfoot = feet
        self.c_vertex = c_vertex
        dH = s.dist(head)
        self.dH = dH
        self.armpits = []
        for hand, foot in ((self.lhand, self.lfoot), (self.rhand, self.rfoot)):
            pth = s.path(hand, foot)
            self.armpits.append(int(pth[np.argmin(dH[pth])]))
        self.height = float(np.linalg.norm(V[head] - crotch_x)
                            + min(dC[self.lfoot], dC[self.rfoot]))

    def _tips(self, d0: np.ndarray) -> list:
        """The five largest local maxima of `d0`, each the highest within its ball, far apart."""
        s = self.surf
        G = s.G
        # vertices not below any graph neighbour
        nb_max = np.full(len(d0), -np.inf)
        rows = np.repeat(np.arange(len(d0)), np.diff(G.indptr))
        np.maximum.at(nb_max, rows, d0[G.indices])
        cand = np.flatnonzero(np.isfinite(d0) & (d0 >= nb_max))
        cand = cand[np.argsort(-d0[cand], kind="stable")]
        tips: list = []
        r_sep, r_ball = _EXTREMITY_RADIUS * s.scale, _REFINE_RADIUS * s.scale
        for v in cand:
            if len(tips) == 5:
                break
            if tips and min(s.dist(t)[v] for t in tips) <= r_sep:
                continue
            ball = dijkstra(G, directed=False, indices=int(v), limit=r_ball)
            if d0[np.isfinite(ball)].max() > d0[v] + 1e-9 * s.scale:
                continue
            tips.append(int(v))
        if len(tips) < 5:
            raise WorkbenchError(f"{s.what}: found {len(tips)} extremities, a humanoid needs 5 "
                                 "(head, two hands, two feet)")
        return tips

    def parts(self, mesh: Mesh) -> BodyParts:
        s = self.surf

        def sp_(fb):
            f, b = fb
            return SurfacePoint(int(s.face_ids[f]), b)

        v = s.vertex_point
        return BodyParts(head_top=sp_(v(self.head)), left_hand=sp_(v(self.lhand)),
                         right_hand=sp_(v(self.rhand)), left_foot=sp_(v(self.lfoot)),
                         right_foot=sp_(v(self.rfoot)), crotch=sp_(self.crotch),
                         left_armpit=sp_(v(self.armpits[0])), right_armpit=sp_(v(self.armpits[1])),
                         up=_read_only(self.up), front=_read_only(self.front),
                         left=_read_only(self.left), height=self.height)


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


def _check_mesh(mesh, what):
    if not isinstance(mesh, Mesh):
        raise WorkbenchError(f"{what}: expected a Mesh, got {type(mesh).__name__}")


def find_body_parts(mesh: Mesh) -> BodyParts:
    """Head top, hand and foot tips, crotch, armpits and the body frame of a humanoid mesh.

    See the module docstring (steps 1-5) for the method. Nothing is assumed
    about the mesh's orientation, position, scale or pose beyond "a
    humanoid with five tips whose feet point forward".

    Parameters
    ----------
    mesh : Mesh
        A humanoid; only its largest component is used.

    Returns
    -------
    BodyParts

    Raises
    ------
    WorkbenchError
        If the mesh does not have the structure of a humanoid (five tips,
        hands nearer the head than the feet, a midline between the feet).
    """
    _check_mesh(mesh, "find_body_parts")
    return _Body(_Surface(mesh, mesh.name or "mesh")).parts(mesh)


# ================================================================ auto landmarks
def _find_neck(pers: np.ndarray) -> float:
    """Index (fractional) of the neck in cross-section perimeters ordered shoulders -> head top.

    The neck is the deepest valley after the widest section (the shoulders)
    relative to the widest section above it (the head), taken as the middle
    of the part of the valley within a quarter of its depth from the bottom.
    """
    pers = np.asarray(pers, dtype=np.float64)
    n = len(pers)
    above = np.maximum.accumulate(pers[::-1])[::-1]
    nxt = np.r_[above[1:], -np.inf]
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.where(nxt > 0, pers / nxt, np.inf)
    score[: int(np.argmax(pers)) + 1] = np.inf
    score[-3:] = np.inf
    if not np.isfinite(score).any():
        return float(np.argmin(pers))
    j = int(np.argmin(score))
    thr = pers[j] + 0.25 * (nxt[j] - pers[j])
    lo = hi = j
    while lo > 0 and pers[lo - 1] < thr:
        lo -= 1
    while hi < n - 1 and pers[hi + 1] < thr:
        hi += 1
    return 0.5 * (lo + hi)


_NECK_SCAN = 41     # cross-sections between the armpit level and the head top


@dataclass(frozen=True)
class _Plan:
    """Which candidate landmarks to compute: relative levels and angles per body region."""

    head: tuple            # fractions neck -> head top
    neck_angles: tuple
    chest: tuple           # fractions neck -> armpit level (midline front and back)
    trunk: tuple           # fractions armpit level -> crotch
    leg: tuple             # fractions foot tip -> crotch
    arm: tuple             # fractions hand tip -> armpit
    angles: dict           # region -> angles (radians)

    @classmethod
    def make(cls, n: int, rng: np.random.Generator) -> "_Plan":
        k = max(1, math.ceil(math.sqrt(n / 70.0)))

        def levels(lo, hi, m):
            m = m * k
            phase = rng.uniform(0.25, 0.75)
            return tuple(float(lo + (hi - lo) * (i + phase) / m) for i in range(m))

        def angles(m):
            m = 4 * k if m is None else m
            off = rng.uniform(0.0, 2 * math.pi / m)
            return tuple(float(off + 2 * math.pi * i / m) for i in range(m))

        return cls(head=levels(0.2, 0.85, 2), neck_angles=angles(None), chest=levels(0.1, 0.9, 3),
                   trunk=levels(0.05, 0.95, 5), leg=levels(0.05, 0.95, 7), arm=levels(0.05, 0.95, 6),
                   angles={r: angles(None) for r in ("head", "trunk", "LL", "RL", "LA", "RA")})


def _level_picks(body: _Body, out: dict, name: str, phi: np.ndarray, values, path, angles):
    s = body.surf
    V = s.V
    for j, value in enumerate(values):
        ring, k = s.ring_on_path(phi, float(value), path)
        if ring is None or len(ring[0]) < 3:
            continue
        fr = _ring_frame(ring[0])
        if fr is None:
            continue
        c, n, _ = fr
        tang = V[path[min(k + 3, len(path) - 1)]] - V[path[max(k - 3, 0)]]
        if n @ tang < 0:
            n = -n
        ref = body.front if abs(n @ body.front) < 0.7 else body.up
        for a, theta in enumerate(angles):
            hit = _ray_pick(*ring, c, n, ref, theta)
            if hit is not None:
                out[f"{name}.{j}.{a}"] = hit


def _candidates(body: _Body, plan: _Plan) -> dict:
    """``{name: (face, bary)}`` in the surface's numbering; the same names on every mesh."""
    s = body.surf
    out = {"head_top": s.vertex_point(body.head), "left_hand_tip": s.vertex_point(body.lhand),
           "right_hand_tip": s.vertex_point(body.rhand), "left_foot_tip": s.vertex_point(body.lfoot),
           "right_foot_tip": s.vertex_point(body.rfoot), "crotch": body.crotch}
    dC, dH = body.dC, body.dH
    p_hc = s.path(body.head, body.c_vertex)
    la, ra = body.armpits
    s_head = dC[body.head]
    s_arm = 0.5 * (dC[la] + dC[ra])
    # neck: the narrowest cross-section (convex hull) between the armpit level and the head top
    values = s_arm + (s_head - s_arm) * np.linspace(0.1, 0.9, _NECK_SCAN)
    pers = np.zeros(_NECK_SCAN)
    for i, value in enumerate(values):
        ring, _ = s.ring_on_path(dC, float(value), p_hc)
        fr = None if ring is None or len(ring[0]) < 3 else _ring_frame(ring[0])
        pers[i] = 0.0 if fr is None else _hull_perimeter(ring[0], fr[0], fr[1])
    s_neck = float(np.interp(_find_neck(pers), np.arange(_NECK_SCAN), values))
    _level_picks(body, out, "head", dC, s_neck + (s_head - s_neck) * np.asarray(plan.head), p_hc,
                 plan.angles["head"])
    _level_picks(body, out, "neck", dC, [s_neck], p_hc, plan.neck_angles)
    # chest: front and back midline (above the armpits the cross-sections run into the arms)
    mid_field = (s.dist(body.lhand) + s.dist(body.lfoot)) - (s.dist(body.rhand) + s.dist(body.rfoot))
    midline = s.ring(mid_field, 0.0, body.c_vertex)
    if midline is not None:
        cx = s.position(*body.crotch)
        for j, t in enumerate(plan.chest):
            pts = _crossings(s, *midline, dC, s_neck + (s_arm - s_neck) * t)
            if len(pts) >= 2:
                proj = [(s.position(*p) - cx) @ body.front for p in pts]
                out[f"chest.{j}.front"] = pts[int(np.argmax(proj))]
                out[f"chest.{j}.back"] = pts[int(np.argmin(proj))]
    # trunk: cross-sections of the distance from the head, armpit level -> crotch
    h_arm = 0.5 * (dH[la] + dH[ra])
    h_crotch = dH[body.c_vertex]
    _level_picks(body, out, "trunk", dH, h_arm + (h_crotch - h_arm) * np.asarray(plan.trunk), p_hc,
                 plan.angles["trunk"])
    # limbs: from the tip to the root; each level is a ring of the distance from the farther end
    for name, tip, root, fracs in (("LL", body.lfoot, body.c_vertex, plan.leg),
                                   ("RL", body.rfoot, body.c_vertex, plan.leg),
                                   ("LA", body.lhand, la, plan.arm), ("RA", body.rhand, ra, plan.arm)):
        d_tip, d_root = s.dist(tip), s.dist(root)
        L = d_tip[root]
        pth = s.path(tip, root)
        fr = np.asarray(fracs)
        lo, hi = fr[fr < 0.5], fr[fr >= 0.5]
        _level_picks(body, out, name + ".lo", d_root, (1 - lo) * L, pth, plan.angles[name])
        _level_picks(body, out, name + ".hi", d_tip, hi * L, pth, plan.angles[name])
    return out


_ANCHORS = ("head_top", "left_hand_tip", "right_hand_tip", "left_foot_tip", "right_foot_tip", "crotch")

# Pair weights (step 8 of the module docstring): the middle fingertips are found to 0.0-0.1 % of the
# height on every benchmark pair, the other points are 0.2-2 % off.
_TIP_WEIGHTS = {"left_hand_tip": 10.0, "right_hand_tip": 10.0}


@dataclass(frozen=True, eq=False)
class AutoLandmarks:
    """What :func:`auto_landmarks_detailed` found.

    Attributes
    ----------
    landmarks : Landmarks
        ``n`` pairs (the six named anchors first).
    names : tuple of str
        A name per pair (``"head_top"``, ``"left_hand_tip"``, ``"LA.hi.2.1"`` =
        left arm, upper half, level 2, angle 1 ...), the same on both meshes.
    source_parts, target_parts : BodyParts
    n_candidates : int
        Pairs found on both meshes before the farthest-point selection.
    seconds : float
    """

    landmarks: Landmarks
    names: tuple
    source_parts: BodyParts
    target_parts: BodyParts
    n_candidates: int
    seconds: float

    def index(self, name: str) -> int:
        """The pair number of the landmark called `name`."""
        try:
            return self.names.index(name)
        except ValueError:
            raise WorkbenchError(f"no automatic landmark named {name!r}") from None


def auto_landmarks_detailed(source_mesh: Mesh, target_mesh: Mesh, *, n: int = 60,
                            seed: int = 0) -> AutoLandmarks:
    """:func:`auto_landmarks` with the pairs' names, the body parts found on each mesh and the time.

    Parameters
    ----------
    source_mesh, target_mesh : Mesh
    n : int, keyword-only
        Number of pairs (>= 3).
    seed : int, keyword-only
        >= 0, for ``numpy.random.default_rng``.

    Returns
    -------
    AutoLandmarks
    """
    t0 = time.perf_counter()
    _check_mesh(source_mesh, "auto_landmarks: source_mesh")
    _check_mesh(target_mesh, "auto_landmarks: target_mesh")
    if not _is_int(n) and not isinstance(n, np.integer):
        raise WorkbenchError(f"auto_landmarks: n must be an integer, got {n!r}")
    n = int(n)
    if n < MIN_PAIRS:
        raise WorkbenchError(f"auto_landmarks: n = {n}, need at least {MIN_PAIRS} pairs for alignment")
    if (not _is_int(seed) and not isinstance(seed, np.integer)) or seed < 0:
        raise WorkbenchError(f"auto_landmarks: seed must be an integer >= 0, got {seed!r}")
    plan = _Plan.make(n, np.random.default_rng(int(seed)))
    bodies, cands = [], []
    for mesh, side in ((source_mesh, "source"), (target_mesh, "target")):
        label = f"auto_landmarks: {side} mesh" + (f" {mesh.name!r}" if mesh.name else "")
        body = _Body(_Surface(mesh, label))
        bodies.append(body)
        cands.append(_candidates(body, plan))
    src_s, tgt_s = bodies[0].surf, bodies[1].surf
    names = [k for k in cands[0] if k in cands[1]]
    # drop candidates that coincide on either mesh (two rays hitting one point)
    P_src = np.array([src_s.position(*cands[0][k]) for k in names])
    P_tgt = np.array([tgt_s.position(*cands[1][k]) for k in names])
    keep = np.ones(len(names), dtype=bool)
    for P, surf in ((P_src, src_s), (P_tgt, tgt_s)):
        for i, j in sorted(cKDTree(P).query_pairs(1e-6 * surf.scale)):
            if keep[i] and keep[j]:
                keep[j] = False
    names = [k for k, ok in zip(names, keep) if ok]
    P_src = P_src[keep]
    n_cand = len(names)
    if n_cand < n:
        raise WorkbenchError(f"auto_landmarks: found {n_cand} corresponding points on both meshes, "
                             f"fewer than n = {n}")
    # farthest-point sampling on the source, after the named anchors
    chosen = [names.index(a) for a in _ANCHORS if a in names][:n]
    dmin = np.full(n_cand, np.inf)
    for i in chosen:
        dmin = np.minimum(dmin, np.linalg.norm(P_src - P_src[i], axis=1))
    if not chosen:
        chosen, dmin = [0], np.linalg.norm(P_src - P_src[0], axis=1)
    while len(chosen) < n:
        i = int(np.argmax(dmin))
        chosen.append(i)
        dmin = np.minimum(dmin, np.linalg.norm(P_src - P_src[i], axis=1))
    sel = [names[i] for i in chosen]

    def points(c, surf):
        out = []
        for k in sel:
            face, bary = c[k]
            bary = np.clip(bary, 0.0, 1.0)
            out.append(SurfacePoint(int(surf.face_ids[face]), bary / bary.sum()))
        return out

    weights = [_TIP_WEIGHTS.get(k, 1.0) for k in sel]
    lm = Landmarks(points(cands[0], src_s), points(cands[1], tgt_s), weights=weights)
    validate_landmarks(lm, source_mesh, target_mesh)
    seconds = time.perf_counter() - t0
    logger.info("auto_landmarks: %d pairs from %d candidates in %.2f s", n, n_cand, seconds)
    return AutoLandmarks(lm, tuple(sel), bodies[0].parts(source_mesh), bodies[1].parts(target_mesh),
                         n_cand, seconds)


def auto_landmarks(source_mesh: Mesh, target_mesh: Mesh, *, n: int = 60, seed: int = 0) -> Landmarks:
    """Corresponding landmark pairs between two humanoid meshes, with no user input.

    Both meshes must be humanoids (head, two arms, two legs, feet pointing
    forward); their topology, vertex count, scale, position, orientation and
    (within reason) pose may differ. The method is described in the module
    docstring: five tips, crotch, armpits and neck found from geodesic
    distances, a body frame (up, front, anatomical left) on each mesh, and
    points on cross-sections at the same relative levels and angles.

    Parameters
    ----------
    source_mesh, target_mesh : Mesh
        Triangle meshes; only each one's largest component is used.
    n : int, keyword-only
        Number of pairs (>= 3; the thesis uses >= 50). The first six are
        head top, left / right hand tip, left / right foot tip, crotch.
    seed : int, keyword-only
        Shifts the levels and angles of the candidates
        (``numpy.random.default_rng(seed)``); the same seed gives the same
        pairs.

    Returns
    -------
    Landmarks
        `n` pairs of exact surface points (face of the input mesh + barycentric).

    Raises
    ------
    WorkbenchError
        If a mesh does not look like a humanoid, or fewer than `n` points
        could be placed on both meshes.

    Notes
    -----
    Against the true correspondence of MakeHuman shape variants (same
    topology) the mean error is 0.6-1.1 % of body height (max 2.6 %), on the
    decimated topologies 0.6-1.5 % (table in the module docstring). About
    0.45 s for two 13380-vertex bodies.

    Examples
    --------
    >>> from workbench.assets.makehuman import load_body_mesh, Shape, PRESETS   # doctest: +SKIP
    >>> lm = auto_landmarks(load_body_mesh(Shape()), load_body_mesh(PRESETS["child"]))  # doctest: +SKIP
    >>> len(lm)                                                                 # doctest: +SKIP
    60
    """
    return auto_landmarks_detailed(source_mesh, target_mesh, n=n, seed=seed).landmarks


def resolve_landmarks(landmarks, source_mesh: Mesh, target_mesh: Mesh, *, n: int = 60,
                      seed: int = 0) -> Landmarks:
    """The landmarks a stage was given: a file, a :class:`Landmarks` object or ``"auto"``.

    The form ``workbench.correspond(..., landmarks=...)`` accepts (issue 3, pipeline).

    Parameters
    ----------
    landmarks : str, PathLike or Landmarks
        A landmark file (:func:`load_landmarks`), landmarks built in memory
        (checked by :func:`validate_landmarks`), or ``"auto"``
        (:func:`auto_landmarks` with `n` and `seed`).
    source_mesh, target_mesh : Mesh
    n, seed : int, keyword-only
        For ``"auto"`` only.

    Returns
    -------
    Landmarks
    """
    if isinstance(landmarks, Landmarks):
        validate_landmarks(landmarks, source_mesh, target_mesh)
        return landmarks
    if isinstance(landmarks, str) and landmarks == "auto":
        return auto_landmarks(source_mesh, target_mesh, n=n, seed=seed)
    if isinstance(landmarks, (str, os.PathLike)):
        return load_landmarks(landmarks, source_mesh, target_mesh)
    raise WorkbenchError(f"landmarks: expected a file path, a Landmarks object or 'auto', "
                         f"got {type(landmarks).__name__}")


# ======================================================================= quality
@dataclass(frozen=True, eq=False)
class LandmarkErrors:
    """Distances of landmark target points from their true positions.

    Attributes
    ----------
    distances : (K,) float64
        In the target's units.
    percent : (K,) float64
        ``100 * distances / height``.
    height : float
        The body height used (see :func:`landmark_errors`).
    mean, p95, max : float
        Of `percent` (% of body height).
    """

    distances: np.ndarray
    percent: np.ndarray
    height: float
    mean: float
    p95: float
    max: float

    def worst(self, k: int = 5) -> np.ndarray:
        """``(k,) int64``: the pair numbers with the largest errors, worst first."""
        return np.argsort(-self.percent, kind="stable")[:k]

    def __repr__(self) -> str:
        return (f"LandmarkErrors(K={len(self.distances)}, mean={self.mean:.2f} %, p95={self.p95:.2f} %, "
                f"max={self.max:.2f} % of height {self.height:.4g})")


def true_target_positions(landmarks: Landmarks, truth_mesh: Mesh, *,
                          target_mesh: Mesh | None = None) -> np.ndarray:
    """Where each pair's source point truly lies on the target, from a known correspondence.

    Parameters
    ----------
    landmarks : Landmarks
    truth_mesh : Mesh
        The source's topology (same faces) in the target's shape, e.g. a
        MakeHuman shape variant of the source, or the source itself when the
        target is a remeshing of the same shape.
    target_mesh : Mesh, optional, keyword-only
        If given (a target of another topology with the shape of
        `truth_mesh`), the points are moved to their closest points on it
        (:func:`workbench.geometry.closest.closest_points`).

    Returns
    -------
    (K, 3) float64
    """
    _check_mesh(truth_mesh, "true_target_positions: truth_mesh")
    if not isinstance(landmarks, Landmarks):
        raise WorkbenchError(f"true_target_positions: expected Landmarks, got {type(landmarks).__name__}")
    for k, p in enumerate(landmarks.source):
        p.check_on(truth_mesh, f"true_target_positions: pair {k}: source")
    P = _positions(landmarks.source, truth_mesh)
    if target_mesh is not None:
        _check_mesh(target_mesh, "true_target_positions: target_mesh")
        from ..geometry.closest import closest_points
        P = closest_points(P, target_mesh.V, target_mesh.F).points
    return np.asarray(P, dtype=np.float64)


def landmark_errors(landmarks: Landmarks, source_mesh: Mesh, target_mesh: Mesh,
                    true_target_positions, *, height: float | None = None) -> LandmarkErrors:
    """How far each landmark's target point is from where it should be.

    Parameters
    ----------
    landmarks : Landmarks
        ``K`` pairs on `source_mesh` / `target_mesh`.
    source_mesh, target_mesh : Mesh
    true_target_positions : (K, 3) array_like of float
        The true position on the target of each pair's source point (see
        :func:`true_target_positions`).
    height : float, optional, keyword-only
        Body height for the percentages; by default the target's extent
        along Y (the package's up axis, DESIGN.md).

    Returns
    -------
    LandmarkErrors
        Mean, 95th percentile and max in % of `height` (the benchmark's unit).
    """
    if not isinstance(landmarks, Landmarks):
        raise WorkbenchError(f"landmark_errors: expected Landmarks, got {type(landmarks).__name__}")
    _check_mesh(source_mesh, "landmark_errors: source_mesh")
    _check_mesh(target_mesh, "landmark_errors: target_mesh")
    K = len(landmarks)
    T = np.asarray(true_target_positions, dtype=np.float64)
    if T.shape != (K, 3):
        raise WorkbenchError(f"landmark_errors: true_target_positions: expected shape ({K}, 3), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise WorkbenchError("landmark_errors: true_target_positions: non-finite value")
    if K == 0:
        raise WorkbenchError("landmark_errors: no landmarks")
    _, P = landmarks.positions(source_mesh, target_mesh)
    h = float(np.ptp(target_mesh.V[:, 1])) if height is None else float(height)
    if not np.isfinite(h) or h <= 0:
        raise WorkbenchError(f"landmark_errors: height must be a positive number, got {height!r}")
    d = np.linalg.norm(P - T, axis=1)
    pc = 100.0 * d / h
    return LandmarkErrors(distances=d, percent=pc, height=h, mean=float(pc.mean()),
                          p95=float(np.percentile(pc, 95)), max=float(pc.max()))
