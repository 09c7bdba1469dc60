"""The geometric correspondence pipeline: landmarks -> alignment -> posing -> fairing -> fitting -> final model.

Each stage is cached on disk (see :mod:`workbench.stages.base`), so a
notebook re-running the pipeline recomputes only what a changed parameter
affects. :func:`correspond` is the public entry point.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from .errors import WorkbenchError
from .model import Landmarks, Mesh
from .stages.alignment import Alignment, AlignmentParams, AlignmentResult
from .stages.base import Stage
from .stages.correspondence import FinalModel, FinalModelParams, FinalModelResult
from .stages.decimation import Decimation, DecimationParams
from .stages.fairing import Fairing, FairingParams, FairingResult
from .stages.fitting import Fitting, FittingParams, FittingResult
from .stages.posing import Posing, PosingParams, PosingResult
from .stages.refinement import Refinement, RefinementParams
from .stages.reference import Reference, ReferenceParams, ReferenceResult

logger = logging.getLogger(__name__)

__all__ = ["correspond", "CorrespondenceResult", "Pipeline", "AutoLandmarks", "AutoLandmarksParams",
           "AUTO_LANDMARK_MU3", "AUTO_POSE_THRESHOLD", "AUTO_SYMMETRIC", "LANDMARK_LATE_ENTRIES",
           "LANDMARK_LATE_ITERATIONS", "automatic_params", "fast_params",
           "fitting_reference"]

#: The fitting's landmark weight for automatic landmarks (when ``mu3`` is not given).
#: They are good to about 0.7 % of the height (median, benchmark pairs), so they place
#: the alignment and the fairing but should not hold the fit: on three benchmark pairs
#: mu3 = 10 / 1 / 0.1 / 0.01 gave 0.44 / 0.41 / 0.29 / 0.19 % mean error (child),
#: 0.37 / 0.34 / 0.27 / 0.29 (short thin woman), 0.34 / 0.29 / 0.24 / 0.25 (tall heavy man).
AUTO_LANDMARK_MU3 = 0.1

#: The fitting's backward closest-point weight for automatic landmarks (when ``symmetric`` is not
#: given; given landmarks get ``FittingParams``' 4). Their fits slide along smooth limbs, and a
#: stronger pull of target vertices on their nearest source vertices can lock a slid part a vertex
#: ring off. On 21 benchmark pairs, 4 instead of 2 in the refit lowered the mean on 14 (median
#: 0.1930 -> 0.1923 %) and raised it on 6 (the short thin woman T-posed 0.298 -> 0.302 %), but p95
#: rose on 17; in both fits, the woman's other topology went 0.196 -> 0.218 %.
AUTO_SYMMETRIC = 2.0

#: The posing's threshold for automatic landmarks (unless `pose_threshold` is given): each
#: fit poses the source only when an aligned landmark is farther from its target than this
#: fraction of the target's bounding-box diagonal. On the benchmark's same-pose pairs the largest
#: residual is 2.3-3.9 % of the diagonal, on T-posed targets 11-17 %; below it, posing by
#: estimated landmarks built their errors into the fit's start (short thin woman 0.193 -> 0.209 %).
AUTO_POSE_THRESHOLD = 0.06

#: ARAP steps on the source after the posing's coarse level, for automatic landmarks (given
#: ones take ``PosingParams``' 0, the carried coarse pose). On six T-posed targets, 0 raised the
#: automatic landmarks' median mean error 0.257 -> 0.278 % (the muscular man 0.234 -> 0.268 %):
#: their refit's posed reference wants its handles in place.
AUTO_POSE_ITERATIONS = 10


#: Schedule entries that take the smooth landmark-shaped rest frames (``ReferenceResult.late``) where
#: the fit has them (given landmarks on a target in the source's pose), unless ``late_entries`` is
#: given. Measured on four pairs (true landmarks, mean / p95 %, 30 outer iterations at most): 1 entry
#: gave the resampled tall heavy man 0.0945 / 0.305 and the resampled child 0.130 / 0.359; 2 entries
#: 0.0939 / 0.301 and 0.127 / 0.349; 3 lost the tall heavy man's gain (0.106 / 0.345).
LANDMARK_LATE_ENTRIES = 2

#: Cap on the outer iterations of each of those entries, unless ``late_iterations`` is given. They
#: stop on the movement tolerance after 13-20: with 20 or 30 the results are the same (45-53 outer
#: iterations in all). 10 cost accuracy for about 0.6 s: the decimated child 0.1027 / 0.280 ->
#: 0.1035 / 0.286, the resampled child 0.127 / 0.352 -> 0.128 / 0.357, the resampled short thin woman
#: 0.115 / 0.415 -> 0.118 / 0.422, the decimated old heavy short woman 0.121 / 0.352 -> 0.127 / 0.418.
LANDMARK_LATE_ITERATIONS = 20


def automatic_params() -> dict:
    """What ``correspond(.., "auto")`` sets for landmarks it found, to pass with pairs found beforehand.

    Automatic landmarks keep the aligned source's rest frames (``rest_frames="aligned"``, see
    :mod:`workbench.stages.reference`): frames shaped by their pairs would carry those pairs' errors.

    >>> sorted(automatic_params())
    ['mu3', 'pose_iterations', 'pose_threshold', 'refine_passes', 'rest_frames', 'symmetric']
    """
    return {"mu3": AUTO_LANDMARK_MU3, "refine_passes": 1, "pose_threshold": AUTO_POSE_THRESHOLD,
            "pose_iterations": AUTO_POSE_ITERATIONS, "symmetric": AUTO_SYMMETRIC, "rest_frames": "aligned"}


def fast_params() -> dict:
    """The fast preset: ``correspond(.., **fast_params())`` skips what costs the most time for the least accuracy.

    Given landmarks keep the aligned source's rest frames (``rest_frames="aligned"``: no
    :mod:`workbench.stages.reference` stage, and its late entries' longer caps), and automatic
    ones get their refit only on a target whose pose differs from the source's
    (``refine_where="posed"``, :mod:`workbench.stages.refinement`), where it pays the most.
    The correspondence benchmark runs it as ``workbench_fast`` (2026-12-24 10:09, AMD EPYC,
    ``--repeats 3``; medians over the nine same-pose pairs, mean / p95 % of the height):

    - true landmarks: 0.0903 / 0.249 % in 3.24 s by default, 0.0985 / 0.275 % in 2.65 s; on the
      three 13380 -> 5353 pairs 2.3 s, 3.7x faster than the faster non-rigid ICP (default
      2.6-2.8x), every mean and p95 still under half the best peer's;
    - automatic landmarks: 0.171 / 0.732 % in 4.90 s, 0.187 / 0.899 % in 2.49 s (3.6-3.9x the
      faster non-rigid ICP on the 5353-vertex pairs, default 1.8-2.0x);
    - targets in another pose (three T-posed bodies): given landmarks keep the posed source's
      frames either way, and automatic ones get their refit as by default, so both give the
      default's result to the digit in the default's time. Without that refit the T-posed
      targets' median went 0.221 -> 0.361 % mean.

    Keys given beside it win: ``{**fast_params(), "refine_where": "always"}`` refits on every
    target, ``{**fast_params(), "refine_passes": 0}`` on none.

    >>> sorted(fast_params().items())
    [('refine_where', 'posed'), ('rest_frames', 'aligned')]
    """
    return {"rest_frames": "aligned", "refine_where": "posed"}


@dataclass(frozen=True)
class AutoLandmarksParams:
    """Automatic landmarks: how many pairs, and the seed of the sampling."""

    n: int = 60
    seed: int = 0


@dataclass(frozen=True, eq=False)
class AutoLandmarksResult:
    landmarks: Landmarks
    seconds: float = 0.0


class AutoLandmarks(Stage):
    """``AutoLandmarks(n=60).run(source, target)`` -> landmarks found without user input."""

    name = "auto_landmarks"
    version = 2
    Params = AutoLandmarksParams

    @staticmethod
    def compute(p: AutoLandmarksParams, source: Mesh, target: Mesh) -> AutoLandmarksResult:
        from .stages.landmarks import auto_landmarks
        return AutoLandmarksResult(auto_landmarks(source, target, n=p.n, seed=p.seed))


@dataclass(frozen=True, eq=False)
class CorrespondenceResult:
    """Every intermediate of :func:`correspond`.

    Attributes
    ----------
    new_source : Mesh
        Source topology, target shape.
    aligned, posed, faired_source, faired_target, fitted : Mesh
        ``posed``: the aligned source bent into the target's pose (:mod:`workbench.stages.posing`).
    landmarks : Landmarks
        The pairs given or found.
    alignment, posing, fairing, fitting, final : stage results (with their histories)
        Of the last fit.
    timings : pandas.DataFrame
        One row per stage: ``seconds`` (this call: a cache hit is fast), ``cached``,
        ``computed_seconds`` (what computing the stage took, also for a cache hit), vertex counts.
        A refit's rows are labelled ``"alignment (refit)"`` and so on.
    refined_landmarks : Landmarks or None
        The pairs of the last refit (:mod:`workbench.stages.refinement`), None without one.
    first_fit : Mesh or None
        The first fit's new source when refits followed it, else None.
    reference : ReferenceResult or None
        The last fit's landmark-shaped rest frames (:mod:`workbench.stages.reference`), None where
        it kept the aligned or the posed source's.
    target_face_map : (m,) int64 or None
        Where the target had zero-area or duplicate faces, which the stages drop (logged): for
        each face of the target they used (``final.faces`` and ``landmarks`` index them, and so
        do ``faired_target``'s faces unless ``fit_target`` is set), its index in the target as
        given; None when none was dropped.
    source_face_map : (m_s,) int64 or None
        The same for the source: for each face of ``new_source`` (the source's faces less its
        zero-area and duplicate ones), its index in the source as given; None when none was dropped.
    source_vertex_map : (n_s,) int64 or None
        For each vertex of ``new_source``, its index in the source as given, where vertices on no
        face (also those left on none by dropped faces) were dropped (logged); None when none was.
    fit_target : Mesh or None
        Where the target had more than ``max_target_vertices`` vertices
        (:mod:`workbench.stages.decimation`): its decimated copy, which the stages up to the fit
        used (``faired_target`` has its topology, ``refined_landmarks`` point on it), while
        ``new_source``, ``final`` and ``landmarks`` are on the target; None otherwise.
    """

    new_source: Mesh
    aligned: Mesh
    faired_source: Mesh
    faired_target: Mesh
    fitted: Mesh
    landmarks: Landmarks
    alignment: AlignmentResult
    fairing: FairingResult
    fitting: FittingResult
    final: FinalModelResult
    timings: pd.DataFrame = field(repr=False)
    refined_landmarks: Landmarks | None = None
    first_fit: Mesh | None = None
    posed: Mesh | None = None
    posing: PosingResult | None = None
    reference: ReferenceResult | None = None
    target_face_map: np.ndarray | None = None
    source_face_map: np.ndarray | None = None
    source_vertex_map: np.ndarray | None = None
    fit_target: Mesh | None = None


_STAGE_PARAMS = {"alignment": AlignmentParams, "posing": PosingParams, "reference": ReferenceParams,
                 "fairing": FairingParams, "fitting": FittingParams, "final": FinalModelParams,
                 "landmarks": AutoLandmarksParams, "refinement": RefinementParams,
                 "decimation": DecimationParams}


def _route(params: dict, table: dict | None = None, *, who: str = "correspond") -> dict:
    """Split flat keyword parameters (``lambda1=``, ``mu1=``...) by stage; ``fairing={...}`` also works."""
    table = _STAGE_PARAMS if table is None else table
    out = {k: {} for k in table}
    for key, value in params.items():
        if key in table:
            if dataclasses.is_dataclass(value):
                value = dataclasses.asdict(value)
            if not isinstance(value, dict):
                raise WorkbenchError(f"{who}: {key}= expects a dict or {table[key].__name__}")
            out[key].update(value)
            continue
        owners = [s for s, P in table.items() if key in {f.name for f in dataclasses.fields(P)}]
        if not owners:
            raise WorkbenchError(f"{who}: unknown parameter {key!r}")
        for owner in owners:                 # shared names (preset, solver, tol...) set every stage that has them
            out[owner].setdefault(key, value)
    return out


def _unless_given(given: dict, **defaults) -> dict:
    """The `defaults` whose keys are not in `given` (a stage's parameters as the caller gave them).

    >>> _unless_given({"mu3": 5.0}, mu3=0.1, symmetric=2.0)
    {'symmetric': 2.0}
    """
    return {k: v for k, v in defaults.items() if k not in given}


class Pipeline:
    """The stages in order, each with its parameters; ``run`` returns a :class:`CorrespondenceResult`."""

    def __init__(self, *, cache: bool | str | os.PathLike = True, **params):
        routed = _route(params)
        self.cache = cache
        self.landmark_stage = AutoLandmarks(AutoLandmarksParams(**routed["landmarks"]), cache=cache)
        self.decimation = Decimation(DecimationParams(**routed["decimation"]), cache=cache)
        self.alignment = Alignment(AlignmentParams(**routed["alignment"]), cache=cache)
        self.posing = Posing(PosingParams(**routed["posing"]), cache=cache)
        # estimated landmarks pose the fits' start only where the pose clearly differs, with the fine steps,
        # unless these are given (each on its own, as the fit's mu3 and symmetric below)
        auto_pose = _unless_given(routed["posing"], pose_threshold=AUTO_POSE_THRESHOLD,
                                  pose_iterations=AUTO_POSE_ITERATIONS)
        self.posing_auto = Posing(dataclasses.replace(self.posing.params, **auto_pose), cache=cache) if auto_pose \
            else self.posing
        self.fairing = Fairing(FairingParams(**routed["fairing"]), cache=cache)
        self.reference = Reference(ReferenceParams(**routed["reference"]), cache=cache)
        self.fitting = Fitting(FittingParams(**routed["fitting"]), cache=cache)
        # the smooth landmark-shaped rest frames serve the last LANDMARK_LATE_ENTRIES, capped at
        # LANDMARK_LATE_ITERATIONS outer iterations each, where these are not given
        self._late = _unless_given(routed["fitting"], late_entries=LANDMARK_LATE_ENTRIES,
                                   late_iterations=LANDMARK_LATE_ITERATIONS)
        # automatic landmarks are estimates: the fit trusts them less, and pulls back less, unless told otherwise
        auto = _unless_given(routed["fitting"], mu3=AUTO_LANDMARK_MU3, symmetric=AUTO_SYMMETRIC)
        self.fitting_auto = Fitting(dataclasses.replace(self.fitting.params, **auto), cache=cache) if auto \
            else self.fitting
        self.final = FinalModel(FinalModelParams(**routed["final"]), cache=cache)
        # estimated landmarks are refined from the first fit and fitted again, more strongly
        self.refinement = Refinement(RefinementParams(**routed["refinement"]), cache=cache)
        self.fitting_refined = Fitting(dataclasses.replace(self.fitting.params,
                                                           mu3=self.refinement.params.refine_mu3), cache=cache)
        self.fitting_refined_auto = Fitting(dataclasses.replace(self.fitting_refined.params,
                                                                symmetric=self.fitting_auto.params.symmetric),
                                            cache=cache)

    def _landmarks(self, landmarks, source: Mesh, target: Mesh) -> tuple[Landmarks, dict]:
        t0 = time.perf_counter()
        if isinstance(landmarks, Landmarks):
            from .stages.landmarks import validate_landmarks
            validate_landmarks(landmarks, source, target)
            return landmarks, {"stage": "landmarks", "seconds": time.perf_counter() - t0, "cached": False}
        if isinstance(landmarks, str) and landmarks == "auto":
            cached = self.landmark_stage.is_cached(source, target)
            res = self.landmark_stage.run(source, target)
            return res.landmarks, {"stage": "landmarks (auto)", "seconds": time.perf_counter() - t0, "cached": cached,
                                   "computed_seconds": float(res.seconds)}
        if isinstance(landmarks, (str, os.PathLike)):
            from .stages.landmarks import load_landmarks
            lm = load_landmarks(Path(landmarks), source, target)
            return lm, {"stage": "landmarks (file)", "seconds": time.perf_counter() - t0, "cached": False}
        raise WorkbenchError("correspond: landmarks must be a file path, a Landmarks object or 'auto', "
                             f"got {type(landmarks).__name__}")

    def _timed(self, stage: Stage, label: str, *inputs):
        cached = stage.is_cached(*inputs)
        t0 = time.perf_counter()
        result = stage.run(*inputs)
        return result, {"stage": label, "seconds": time.perf_counter() - t0, "cached": cached,
                        "computed_seconds": float(getattr(result, "seconds", np.nan))}

    def run(self, source: Mesh, target: Mesh, landmarks="auto") -> CorrespondenceResult:
        for what, m in (("source", source), ("target", target)):
            if not isinstance(m, Mesh):
                raise WorkbenchError(f"correspond: {what} must be a Mesh, got {type(m).__name__}")
        given_source, given_target = source, target
        source, source_face_map, source_vertex_map = _checked(source, "source mesh")
        target, target_face_map, _ = _checked(target, "target mesh")
        automatic = isinstance(landmarks, str) and landmarks == "auto"
        rows = []
        # a dense target: the stages up to the fit use a decimated copy, the final model ends on the target
        work, surface = target, None
        limit = self.decimation.params.max_target_vertices
        if limit is not None and target.n_vertices > limit:
            dec, row = self._timed(self.decimation, "decimation", target)
            rows.append(row)
            if dec.decimated:
                work, surface = dec.mesh, target
        # given landmarks name the faces of the meshes as given; found ones those of the repaired ones
        # (on the decimated copy, if any: carried onto the target for the result)
        lm, row = self._landmarks(landmarks, *((source, work) if automatic else (given_source, given_target)))
        rows.append(row)
        if automatic:
            lm_fit = lm
            if surface is not None:
                lm = _targets_onto(lm, work, surface)
        else:
            lm = _on_repaired(lm, given_source, source, source_face_map, given_target, target, target_face_map)
            lm_fit = lm if surface is None else _targets_onto(lm, target, work)
        posing = self.posing_auto if automatic else self.posing
        # landmarks that a refit will re-estimate (automatic ones, or any with refine_passes > 0) are
        # provisional: their fit keeps the aligned source's rest frames; the last fit's may be the posed ones.
        # Whether a refit follows may depend on the pose (refine_where="posed"), known after the posing.
        fit = self._fit(source, work, lm_fit, self.fitting_auto if automatic else self.fitting, rows, "", posing,
                        posed_reference=lambda differs: not automatic and self.refinement.params.passes(
                            automatic, differs=differs) == 0, given=not automatic, surface=surface)
        passes = self.refinement.params.passes(automatic, differs=fit["posing"].differs)
        if automatic and passes == 0 and fit["posing"].differs:
            logger.warning(
                "correspond: the target's pose differs from the source's and refine_passes=0 skips the refit "
                "of the automatic landmarks; on the benchmark's T-posed targets the refit lowered the mean "
                "error from 0.36 to 0.22 % of the height (median)")
        first, refined = None, None
        for k in range(passes):
            first = fit["final"].new_source if first is None else first
            ref, row = self._timed(self.refinement, "landmarks (refined)", lm_fit, source, fit["final"].new_source,
                                   work)
            rows.append(row)
            refined = ref.landmarks
            refit = self.fitting_refined_auto if automatic else self.fitting_refined
            fit = self._fit(source, work, refined, refit, rows, " (refit)", posing, posed_reference=True,
                            given=not automatic, surface=surface)
        timings = _timings(rows)
        timings["source_vertices"] = source.n_vertices
        timings["target_vertices"] = target.n_vertices
        al, po, fa, fi, fm = fit["alignment"], fit["posing"], fit["fairing"], fit["fitting"], fit["final"]
        return CorrespondenceResult(new_source=fm.new_source, aligned=al.aligned, faired_source=fa.faired_source,
                                    faired_target=fa.faired_target, fitted=fi.fitted, landmarks=lm,
                                    alignment=al, fairing=fa, fitting=fi, final=fm, timings=timings,
                                    refined_landmarks=refined, first_fit=first, posed=po.posed, posing=po,
                                    reference=fit["reference"], target_face_map=target_face_map,
                                    source_face_map=source_face_map, source_vertex_map=source_vertex_map,
                                    fit_target=None if surface is None else work)

    def _fit(self, source: Mesh, target: Mesh, lm: Landmarks, fitting: Fitting, rows: list, label: str,
             posing: Posing, *, posed_reference: bool | Callable[[bool], bool], given: bool,
             surface: Mesh | None = None) -> dict:
        """Alignment, posing, fairing, fitting and final model with these landmarks; appends the timing rows.

        With `posed_reference` (given landmarks that no refit follows, or refined ones; not raw
        automatic or otherwise provisional ones) and a pose that
        differs (``PosingResult.differs``), the posed source is the fitting's reference (rest frames),
        so that the stiff steps do not pull the limbs back towards the source's pose; otherwise the
        aligned source is: raw automatic handles distort the posed mesh, and on a pose that does not
        differ the posed mesh adds only the handles' distortions. Where the aligned source would be
        the reference of `given` landmarks (or pairs refined from them) whose fit no refit follows,
        the landmark-shaped frames of :mod:`workbench.stages.reference` replace it (``rest_frames``),
        the smooth one for the last :data:`LANDMARK_LATE_ENTRIES`. A callable `posed_reference` is
        asked once the posing has said whether the pose differs. `surface`: the dense target whose
        decimated copy `target` is, where the final model ends.
        """
        al, row = self._timed(self.alignment, "alignment" + label, source, target, lm)
        rows.append(row)
        po, row = self._timed(posing, "posing" + label, al.aligned, target, lm)
        rows.append(row)
        # the fit starts from the posed source; its rest frames are the aligned source's, or the posed one's
        fa, row = self._timed(self.fairing, "fairing" + label, po.posed, target, lm)
        rows.append(row)
        check_not_collapsed(fa, po.posed, target)
        if callable(posed_reference):
            posed_reference = bool(posed_reference(po.differs))
        reference = fitting_reference(al.aligned, po, trusted=posed_reference,
                                      max_strain=posing.params.pose_reference_strain)
        late, rf = al.aligned, None
        if (reference is al.aligned and given and posed_reference
                and self.reference.params.rest_frames == "landmarks"):
            rf, row = self._timed(self.reference, "reference" + label, al.aligned, target, lm)
            rows.append(row)
            reference, late = rf.stiff, rf.late
            if self._late:
                fitting = Fitting(dataclasses.replace(fitting.params, **self._late), cache=fitting.cache)
        # posed or landmark-shaped rest frames for the stiff entries, the aligned source's or the smooth
        # landmark-shaped ones for the last (FittingParams.late_entries)
        inputs = (fa.faired_source, fa.faired_target, lm, reference)
        if reference is not al.aligned and fitting.params.late_entries:
            inputs += (late,)
        fi, row = self._timed(fitting, "fitting" + label, *inputs)
        rows.append(row)
        fm, row = self._timed(self.final, "final model" + label, fi.fitted, fa.faired_target, target,
                              *(() if surface is None else (surface,)))
        rows.append(row)
        return {"alignment": al, "posing": po, "fairing": fa, "fitting": fi, "final": fm, "reference": rf}


COLLAPSED_AREA = 1e-3
"""A faired mesh keeping less than this fraction of its area has collapsed (see :func:`check_not_collapsed`)."""


def check_not_collapsed(fairing: FairingResult, source: Mesh, target: Mesh) -> None:
    """Raise a WorkbenchError where fairing left either mesh with less than :data:`COLLAPSED_AREA` of its area.

    The literal E_fair's minimum is a point (``form="thesis"`` run long, or a
    wavelength far above the body's size): the fairing stage returns it, as
    notebook 03 shows, but the fitting cannot fit onto it, and its normalisation
    to unit area would turn the point into a numerically singular system.

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.model import Mesh
    >>> from workbench.stages.fairing import FairingResult
    >>> m = Mesh(np.eye(3), np.array([[0, 1, 2]]))
    >>> point = m.with_vertices(np.zeros((3, 3)) + 1e-9 * np.eye(3))
    >>> fa = FairingResult(faired_source=m, faired_target=point, energy=np.zeros(1),
    ...                    landmark_motion=np.zeros(1), landmark_gap=np.zeros(1), iterations=1)
    >>> check_not_collapsed(fa, m, m)
    Traceback (most recent call last):
    ...
    workbench.errors.WorkbenchError: fairing: the faired target keeps 1e-18 of its area: the fairing collapsed it, \
so there is nothing to fit (a smaller wavelength, or fewer thesis_lbfgs_iterations)
    """
    from .geometry.operators import face_areas

    for what, faired, before in (("source", fairing.faired_source, source), ("target", fairing.faired_target, target)):
        kept = float(face_areas(faired.V, faired.F).sum()) / float(face_areas(before.V, before.F).sum())
        if not kept >= COLLAPSED_AREA:
            raise WorkbenchError(f"fairing: the faired {what} keeps {kept:.2g} of its area: the fairing collapsed "
                                 "it, so there is nothing to fit (a smaller wavelength, or fewer "
                                 "thesis_lbfgs_iterations)")


def fitting_reference(aligned: Mesh, posing: PosingResult, *, trusted: bool, max_strain: float) -> Mesh:
    """The mesh whose rest frames the fitting keeps: the posed source or the aligned one.

    The posed source where the pose differs (``posing.differs``), its handles come
    from `trusted` landmarks (given ones that no refit follows, or refined from a first fit) and it is nearly
    isometric to the aligned source (``posing.strain <= max_strain``); else the
    aligned source. Measured on the correspondence benchmark's T-posed targets with
    true landmarks (mean / p95 %, 2026-12-17): 0.157 / 0.589 -> 0.109 / 0.485 (tall
    heavy man), 0.172 / 0.757 -> 0.131 / 0.495 (short thin woman), 0.165 / 0.529 ->
    0.163 / 0.591 (child); their posed sources' strain 0.017-0.022 (refined automatic
    landmarks 0.030-0.048). Raw automatic handles distort the posed mesh, which as the
    reference the fit keeps (the T-posed child decimated to a quarter: 0.30 -> 1.16 %);
    on a pose that does not differ the posed mesh adds only the handles' distortions
    (same-pose pairs 0.070 -> 0.090 %); between MakeHuman and CesiumMan (strain 0.151)
    the handles force a change of proportions into the posed mesh and it cost 2 points
    of body parts. Where it is the posed source, the fit's last schedule entry takes the
    aligned source's rest frames (``FittingParams.late_entries``). Where it is the aligned
    source and the landmarks are given, :class:`Pipeline` replaces it by the landmark-shaped
    frames of :mod:`workbench.stages.reference` (``rest_frames``).

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.model import Mesh
    >>> from workbench.stages.posing import PosingResult
    >>> a = Mesh(np.eye(3), np.array([[0, 1, 2]])); b = a.with_vertices(2 * np.eye(3))
    >>> po = PosingResult(posed=b, handles=np.arange(3), residual_before=np.ones(3), residual=np.zeros(3),
    ...                   differs=True, strain=0.05)
    >>> [fitting_reference(a, po, trusted=t, max_strain=s) is b for t, s in ((True, 0.08), (False, 0.08), (True, 0.01))]
    [True, False, False]
    """
    use = trusted and posing.applied and posing.differs and posing.strain <= max_strain
    return posing.posed if use else aligned


def _timings(rows: list) -> pd.DataFrame:
    """The timing rows as a table; steps that are not cached stages computed what they took."""
    t = pd.DataFrame(rows)
    if "computed_seconds" not in t:
        t["computed_seconds"] = np.nan
    t["computed_seconds"] = t["computed_seconds"].fillna(t["seconds"])
    return t


def stage_seconds(timings) -> dict:
    """Seconds per stage from a timings table, a refit's rows added to their stage's.

    `timings` is a table with ``stage`` and ``seconds`` columns (``.timings`` of a
    result) or a ``{label: seconds}`` dict (a report's ``"seconds"``). A label's
    qualifier in brackets is dropped (``"fitting (refit)"`` counts as ``"fitting"``,
    ``"landmarks (auto)"`` as ``"landmarks"``); stages keep their order.

    Examples
    --------
    >>> t = pd.DataFrame({"stage": ["fitting", "landmarks (refined)", "fitting (refit)"], "seconds": [1.0, 0.5, 2.0]})
    >>> stage_seconds(t)
    {'fitting': 3.0, 'landmarks': 0.5}
    >>> stage_seconds({"landmarks (auto)": 0.25, "alignment": 0.5})
    {'landmarks': 0.25, 'alignment': 0.5}
    """
    out: dict = {}
    rows = timings.items() if isinstance(timings, dict) else zip(timings["stage"], timings["seconds"])
    for stage, seconds in rows:
        key = str(stage).split(" (")[0]
        out[key] = out.get(key, 0.0) + float(seconds)
    return out


def _checked(mesh: Mesh, what: str) -> tuple[Mesh, np.ndarray | None, np.ndarray | None]:
    """Drop what the method can live without, logged; refuse the rest.

    Zero-area and duplicate faces are dropped (WARNING;
    :func:`workbench.geometry.checks.drop_degenerate_faces`): neither covers surface of its own,
    so the surface stays. Then vertices on no face are dropped (INFO;
    :func:`workbench.geometry.checks.clean_mesh`; ``Mesh.vertex_map`` of the result maps back to
    the input's numbering). Non-manifold edges raise WorkbenchError
    (:func:`workbench.geometry.checks.check_mesh`); several components are allowed and logged.
    Kept faces keep their order.

    Returns
    -------
    mesh : Mesh
        The repaired mesh (the input itself when nothing was dropped).
    face_map : (m_kept,) int64 or None
        Each kept face's index in the input; None when no face was dropped.
    vertex_map : (n_kept,) int64 or None
        Each kept vertex's index in the input; None when no vertex was dropped.
    """
    from .geometry.checks import check_mesh, clean_mesh, drop_degenerate_faces

    face_map = vertex_map = None
    repaired, kept = drop_degenerate_faces(mesh, what=what)
    if repaired is not mesh:
        mesh, face_map = repaired, kept
    report = check_mesh(mesh, what=what)
    if report.n_components > 1:
        logger.info("%s has %d components", what, report.n_components)
    if len(report.unreferenced_vertices):
        mesh, vertex_map = clean_mesh(mesh, what=what)
    return mesh, face_map, vertex_map


def _on_repaired(lm: Landmarks, given_source: Mesh, source: Mesh, source_face_map: np.ndarray | None,
                 given_target: Mesh, target: Mesh, target_face_map: np.ndarray | None) -> Landmarks:
    """The landmarks on the repaired meshes (:func:`_checked`): a kept face's points keep their
    barycentric coordinates (renumbered face), a dropped face's move to their closest point (the same
    position: a dropped face covers no surface of its own)."""
    if source_face_map is None and target_face_map is None:
        return lm
    return Landmarks(_points_on_repaired(lm.source, given_source, source, source_face_map),
                     _points_on_repaired(lm.target, given_target, target, target_face_map), weights=lm.weights)


def _targets_onto(lm: Landmarks, mesh: Mesh, other: Mesh) -> Landmarks:
    """`lm` with its target points (on `mesh`) moved to their closest points on `other` (a decimated
    copy of `mesh`, or the other way round); the source points and the weights stay."""
    from .geometry.closest import mesh_query
    from .model import SurfacePoint

    hits = mesh_query(other).query(np.array([p.position(mesh) for p in lm.target]))
    return Landmarks(list(lm.source), [SurfacePoint(int(f), b) for f, b in zip(hits.faces, hits.barycentric)],
                     weights=lm.weights)


def _points_on_repaired(points: list, given: Mesh, repaired: Mesh, face_map: np.ndarray | None) -> list:
    """Surface points of `given` as surface points of `repaired` (see :func:`_on_repaired`)."""
    from .geometry.closest import ClosestPointQuery
    from .model import SurfacePoint

    if face_map is None:
        return list(points)
    new_index = np.full(given.n_faces, -1, dtype=np.int64)
    new_index[face_map] = np.arange(len(face_map))
    moved = [SurfacePoint(int(new_index[p.face]), p.barycentric) if new_index[p.face] >= 0 else None
             for p in points]
    lost = [k for k, p in enumerate(moved) if p is None]
    if lost:
        hits = ClosestPointQuery(repaired.V, repaired.F).query([points[k].position(given) for k in lost])
        for i, k in enumerate(lost):
            moved[k] = SurfacePoint(int(hits.faces[i]), hits.barycentric[i])
    return moved


def correspond(source_mesh: Mesh, target_mesh: Mesh, landmarks="auto", *, cache: bool | str = True,
               **params) -> CorrespondenceResult:
    """Geometric correspondence: give the source's topology the target's shape.

    Parameters
    ----------
    source_mesh, target_mesh : Mesh
        Any topologies.
    landmarks : path, Landmarks or "auto"
        A landmark JSON file, pairs in memory, or ``"auto"`` to find them.
    cache : bool or path, keyword-only
        Cache stage results on disk (default location, or this folder); False to recompute.
    **params
        Stage parameters, flat (``lambda1=0.2, mu1=10, form="thesis"``) or by stage
        (``fairing={...}``, ``fitting=FittingParams(...)``). A flat name that several
        stages have (``preset``, ``solver``, ``tol``, ``max_iterations``) sets all of
        them; a by-stage value wins over a flat one. ``refine_passes`` (default: 1 for
        ``"auto"``, 0 for given landmarks), ``refine_where`` (``"always"``, or ``"posed"``:
        only on a target whose pose differs), ``refine_points`` and ``refine_mu3`` set the
        refits (:mod:`workbench.stages.refinement`): each re-estimates the landmarks
        from the last fit and runs alignment, posing, fairing, fitting and final model again.
        ``pose`` (``"arap"`` or ``"none"``), ``pose_iterations``, ``pose_same_iterations``,
        ``pose_coarse``, ``pose_differs`` and ``pose_threshold`` set the posing
        (:mod:`workbench.stages.posing`); for ``"auto"`` it poses only when an aligned
        landmark is farther than ``AUTO_POSE_THRESHOLD`` of the target's diagonal from its
        target, and finishes the coarse level with ``AUTO_POSE_ITERATIONS`` steps on the
        source (given landmarks keep the carried coarse pose), unless ``pose_threshold`` or
        ``pose_iterations`` is given (each on its own). The coarse level runs only
        where a landmark is farther than ``pose_differs`` (the same 6 %). Where the pose
        differs and the posed source is nearly isometric to the aligned one, given and
        refined landmarks' fits keep the posed source's rest frames (:func:`fitting_reference`).
        ``max_target_vertices`` (default 100000, None for no limit): a denser target (a scan) is
        decimated to about that many vertices for every stage up to the fit, and the final model
        ends on the target as given (:mod:`workbench.stages.decimation`; ``.fit_target``).

    Returns
    -------
    CorrespondenceResult
        ``.new_source`` (source topology, target shape), ``.aligned``, ``.faired_source``,
        ``.faired_target``, ``.fitted``, ``.timings`` and every stage's result (of the last
        fit); after a refit also ``.refined_landmarks`` and ``.first_fit``.
    """
    return Pipeline(cache=cache, **params).run(source_mesh, target_mesh, landmarks)
