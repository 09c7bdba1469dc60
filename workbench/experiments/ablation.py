"""From the thesis to our default, one change at a time: what each departure buys.

``workbench experiments ablation`` writes ``reports/ablation.csv`` and
``reports/ablation.md``. It runs :func:`workbench.correspond` on the
correspondence benchmark's pairs (:func:`~workbench.experiments.datasets.correspondence_pairs`,
the same moves, and the T-posed targets of its second table) with the same
landmarks (true ones: 60 source vertices by farthest-point sampling, every sixth
of 72 held out; automatic ones: :func:`~workbench.stages.landmarks.auto_landmarks`),
in the configurations of :data:`STEPS`. The first is the thesis' method as it
is written (chapter 3): the graph Laplacian with the constant Voronoi weight
1/3, E_fair minimised by early-stopped L-BFGS, the fit of Laplacian coordinates
to one-way closest points at one stiffness for three outer iterations, the
landmarks at the thesis' weight ``mu3 = 10``. Each later step puts back one of
our changes, in the order the pipeline applies them, and the last is the
default (``correspond(source, target, landmarks)`` with nothing else given;
for automatic landmarks with :func:`~workbench.pipeline.automatic_params`,
as ``correspond(.., "auto")`` does).

The errors are those of the correspondence benchmark (the distance of every source
vertex's new position to its true one, in % of the target's height; flipped
triangles against the truth's orientation); ``seconds`` is one run with the
stage cache off, on a shared machine.
"""

from __future__ import annotations

import argparse
import copy
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .._files import atomic_write
from ..errors import WorkbenchError
from ..metrics import correspondence_errors, flipped_triangles
from .datasets import add_pair_arguments, check_poses, correspondence_pairs, posed_pairs
from .timing import machine_line

__all__ = ["Step", "STEPS", "THESIS", "step_params", "run_pair", "summarize", "run_ablation", "add_ablation_parser",
           "cmd_ablation"]

LANDMARK_KINDS = ("truth", "auto")
_KIND_WORDS = {"truth": "true", "auto": "automatic"}

#: the thesis' method as written, as parameters of :func:`workbench.correspond` by stage
THESIS = {
    "fairing": {"preset": "thesis", "form": "thesis"},
    "fitting": {"preset": "thesis", "regularizer": "laplacian", "symmetric": 0.0, "anneal": (1.0,),
                "max_iterations": 3, "mu3": 10.0},
    "posing": {"pose": "none"},
    "reference": {"rest_frames": "aligned"},
    "refinement": {"refine_passes": 0},
}


@dataclass(frozen=True)
class Step:
    """One configuration of the ablation.

    Attributes
    ----------
    name : str
        Short name (a row of the tables).
    change : str
        What this step puts back, against the step before it.
    restores : tuple of (stage, key)
        The keys of :data:`THESIS` it drops, so that the pipeline's own value applies.
    kinds : tuple of str
        The landmark kinds it changes anything for (``"truth"``, ``"auto"``); for the
        others it equals the step before, and is not run.
    """

    name: str
    change: str
    restores: tuple = ()
    kinds: tuple = LANDMARK_KINDS


#: the steps in order, each keeping the changes of those before it
STEPS = (
    Step("thesis", "the thesis as written: graph Laplacian and 1/3 areas, E_fair by early-stopped L-BFGS, "
                   "Laplacian coordinates fitted to one-way closest points, one stiffness, 3 outer iterations"),
    Step("cotangent", "cotangent Laplacian and mixed Voronoi areas (`preset=\"elastiface\"`)",
         (("fairing", "preset"), ("fitting", "preset"))),
    Step("flow", "joint fairing as an implicit flow that cannot collapse (`form=\"flow\"`)", (("fairing", "form"),)),
    Step("deformation", "smoothness of the triangles' deformation gradients instead of Laplacian coordinates "
                        "(`regularizer=\"deformation\"`)", (("fitting", "regularizer"),)),
    Step("schedule", "a stiffness schedule 1 / 0.1 / 0.01 / 0.001 with the landmarks' weight, up to 10 outer "
                     "iterations each (`anneal`, `max_iterations`)",
         (("fitting", "anneal"), ("fitting", "max_iterations"))),
    Step("symmetric", "symmetric closest points: target vertices pull their nearest source vertex too "
                      "(`symmetric`: 4 for given landmarks, 2 for automatic ones)", (("fitting", "symmetric"),)),
    Step("posing", "the aligned source posed by its landmarks as rigidly as possible (`pose=\"arap\"`)",
         (("posing", "pose"),)),
    Step("rest frames", "the fit's rest frames shaped by the landmarks (`rest_frames=\"landmarks\"`; "
                        "automatic landmarks keep the aligned source's)", (("reference", "rest_frames"),),
         kinds=("truth",)),
    Step("weak landmarks", "automatic landmarks trusted less (`mu3 = 0.1`)", (("fitting", "mu3"),), kinds=("auto",)),
    Step("refit", "one refit from the first fit's images of the landmarks and 200 more points (`refine_passes`)",
         (("refinement", "refine_passes"),), kinds=("auto",)),
)


def step_params(k: int, landmarks: str) -> dict:
    """The keyword parameters of :func:`workbench.correspond` for step `k` of :data:`STEPS`.

    Parameters
    ----------
    k : int
        Index into :data:`STEPS`.
    landmarks : {"truth", "auto"}
        ``"auto"`` adds :func:`~workbench.pipeline.automatic_params` under the step's own keys.

    Returns
    -------
    dict
        Stage dictionaries (``{"fitting": {...}, ...}``), plus for automatic landmarks the
        flat keys of ``automatic_params()``; a stage's dictionary wins over a flat key.

    Examples
    --------
    >>> step_params(0, "truth")["fitting"]["regularizer"]
    'laplacian'
    >>> step_params(len(STEPS) - 1, "truth")
    {}
    >>> sorted(step_params(len(STEPS) - 1, "auto"))
    ['mu3', 'pose_iterations', 'pose_threshold', 'refine_passes', 'rest_frames', 'symmetric']
    """
    from ..pipeline import automatic_params

    if landmarks not in LANDMARK_KINDS:
        raise WorkbenchError(f"ablation: landmarks must be 'truth' or 'auto', got {landmarks!r}")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < len(STEPS):
        raise WorkbenchError(f"ablation: step must be an integer in [0, {len(STEPS)}), got {k!r}")
    params = copy.deepcopy(THESIS)
    for step in STEPS[:k + 1]:
        for stage, key in step.restores:
            params[stage].pop(key, None)
    params = {stage: d for stage, d in params.items() if d}
    return {**(automatic_params() if landmarks == "auto" else {}), **params}


def run_pair(pair, kind: str, *, pose: str = "rest", n_landmarks: int = 60, held_every: int = 6,
             seed: int = 0) -> list[dict]:
    """Every step of :data:`STEPS` that changes anything for `kind` on one pair: one row each."""
    from ..pipeline import correspond
    from .correspondence import benchmark_landmarks

    lm = benchmark_landmarks(pair, kind, n_landmarks=n_landmarks, held_every=held_every, seed=seed)[0]
    rows = []
    for k, step in enumerate(STEPS):
        if kind not in step.kinds:
            continue
        t0 = time.perf_counter()
        try:
            res = correspond(pair.source, pair.target, lm, cache=False, **step_params(k, kind))
        except WorkbenchError as exc:
            raise WorkbenchError(f"ablation: step {step.name!r} on {pair.name} ({kind} landmarks): {exc}") from None
        seconds = time.perf_counter() - t0
        X = res.new_source.V
        err = correspondence_errors(X, pair.truth, pair.height)
        rows.append({"pair": pair.name, "pose": pose, "landmarks": kind, "step": step.name, "step_index": k,
                     "source_vertices": pair.source.n_vertices, "target_vertices": pair.target.n_vertices,
                     "seconds": seconds, "mean_%": err["mean"], "p95_%": err["p95"], "max_%": err["max"],
                     "flipped": flipped_triangles(pair.truth, X, pair.source.F)})
    return rows


_COLUMNS = ("pair", "pose", "landmarks", "step", "step_index", "seconds", "mean_%", "p95_%", "max_%", "flipped")


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """Medians over the pairs per pose, landmark kind and step of an ablation table.

    Parameters
    ----------
    df : pandas.DataFrame
        The rows of :func:`run_ablation` (``ablation.csv``): at least ``pair``, ``pose``,
        ``landmarks``, ``step``, ``step_index``, ``seconds``, ``mean_%``, ``p95_%``, ``max_%``,
        ``flipped``.

    Returns
    -------
    pandas.DataFrame
        One row per pose, landmark kind and step, in the steps' order: ``pairs``, the medians, and
        ``mean_change`` (the change of the median mean error against the step before, as text),
        ``fell_on`` / ``rose_on`` (on how many pairs the mean error fell / rose); empty text in
        each group's first row.

    Examples
    --------
    >>> rows = [{"pair": p, "pose": "rest", "landmarks": "truth", "step": s, "step_index": k, "seconds": 1.0,
    ...          "mean_%": m, "p95_%": 2 * m, "max_%": 3 * m, "flipped": 0}
    ...         for p, ms in (("a", (1.0, 0.2)), ("b", (0.8, 0.3))) for k, (s, m) in enumerate(zip(("thesis", "x"), ms))]
    >>> summarize(pd.DataFrame(rows))[["step", "mean_%", "mean_change", "fell_on"]].values.tolist()
    [['thesis', 0.9, '', ''], ['x', 0.25, '-0.65', 2]]
    """
    if not isinstance(df, pd.DataFrame):
        raise WorkbenchError(f"ablation summary: expected a DataFrame, got {type(df).__name__}")
    missing = [c for c in _COLUMNS if c not in df.columns]
    if missing:
        raise WorkbenchError(f"ablation summary: the table lacks the columns {missing}")
    out = []
    for (pose, kind), g in df.groupby(["pose", "landmarks"], sort=False):
        prev = None
        for _, s in g.groupby("step_index", sort=True):
            row = {"pose": pose, "landmarks": kind, "step": s.step.iloc[0], "pairs": len(s),
                   "mean_%": s["mean_%"].median(), "p95_%": s["p95_%"].median(), "max_%": s["max_%"].median(),
                   "flipped": s.flipped.median(), "seconds": s.seconds.median()}
            if prev is None:
                row["mean_change"], row["fell_on"], row["rose_on"] = "", "", ""
            else:
                m = s.set_index("pair")["mean_%"]
                p = prev.set_index("pair")["mean_%"].reindex(m.index)
                row["mean_change"] = f"{row['mean_%'] - prev['mean_%'].median():+.3g}"
                row["fell_on"], row["rose_on"] = int((m < p).sum()), int((m > p).sum())
            out.append(row)
            prev = s
    return pd.DataFrame(out)


def _markdown(df: pd.DataFrame, summary: pd.DataFrame, *, started: str, elapsed: float) -> str:
    from .tables import markdown_table

    steps = "\n".join(f"{k}. **{s.name}**: {s.change}"
                      + ("" if s.kinds == LANDMARK_KINDS else
                         f" (run with {' and '.join(_KIND_WORDS[k] for k in s.kinds)} landmarks only: "
                         "it changes nothing for the other kind)")
                      for k, s in enumerate(STEPS, start=1))
    text = ("# From the thesis to the default, one change at a time\n\n"
            "The correspondence benchmark's pairs (MakeHuman's default body -> three shape variants, each "
            "decimated, on another topology and resampled, moved; and the same variants in a T-pose, decimated) "
            "with the benchmark's landmarks, through the thesis' method as written and then with our changes "
            "put back one by one, each keeping those before it; the last row of each group is the default. "
            "Errors in % of the target's height against the true positions; `flipped`: triangles turned over "
            "against the truth; `seconds`: one run, stage cache off.\n\n"
            f"Command: `workbench experiments ablation`. Started {started}; took {elapsed / 60:.1f} min. "
            f"Machine: {machine_line()}.\n\n## The steps\n\n{steps}\n\n## Medians over the pairs\n\n"
            "`mean_change`: the step's change of the median mean error; `fell_on` / `rose_on`: on how many "
            "pairs its mean error fell / rose against the step before (the others: the same to the bit).\n\n")
    for (pose, kind), g in summary.groupby(["pose", "landmarks"], sort=False):
        where = "targets in the source's pose" if pose == "rest" else f"targets in a {pose.replace('tpose', 'T-pose')}"
        text += f"### {_KIND_WORDS[kind].capitalize()} landmarks, {where}\n\n"
        text += markdown_table(g, ["step", "pairs", "mean_%", "p95_%", "max_%", "flipped", "seconds",
                                   "mean_change", "fell_on", "rose_on"]) + "\n"
    text += "## Every run\n\n" + markdown_table(df, ["pair", "pose", "landmarks", "step", "target_vertices", "seconds",
                                                    "mean_%", "p95_%", "max_%", "flipped"])
    return text


def run_ablation(*, out: str | Path = "reports", landmark_modes=LANDMARK_KINDS, shapes=None,
                 remeshes=("decimate", "topology", "resample"), poses=("tpose",), n_landmarks: int = 60,
                 seed: int = 0, progress: bool = True) -> pd.DataFrame:
    """Run every step on every pair and write ``ablation.csv`` and ``ablation.md`` into `out`.

    Parameters
    ----------
    out : path, keyword-only
        Report folder (created if missing).
    landmark_modes : sequence of {"truth", "auto"}, keyword-only
    shapes : sequence of str, optional, keyword-only
        Target shapes (default: the correspondence benchmark's three).
    remeshes : sequence of str, keyword-only
        As in :func:`~workbench.experiments.datasets.correspondence_pairs`.
    poses : sequence of str, keyword-only
        Also the decimated targets in these poses (``("tpose",)``; empty for none), seeded as the
        correspondence benchmark seeds them.
    n_landmarks, seed : int, keyword-only

    Returns
    -------
    pandas.DataFrame
        One row per pair, landmark kind and step (the CSV).
    """
    from tqdm import tqdm

    modes = tuple(landmark_modes)
    if not modes or any(m not in LANDMARK_KINDS for m in modes):
        raise WorkbenchError(f"ablation: landmark kinds must be among {LANDMARK_KINDS}, got {modes!r}")
    check_poses(poses, who="ablation")
    kw = {} if shapes is None else {"shapes": tuple(shapes)}
    rest = correspondence_pairs(remeshes=tuple(remeshes), seed=seed, **kw)
    pairs = [(p, "rest") for p in rest] + posed_pairs(rest, poses, seed=seed)
    if not pairs:
        raise WorkbenchError("ablation: no pairs (no shapes or remeshings given)")
    started, t0 = time.strftime("%Y-%m-%d %H:%M:%S"), time.perf_counter()
    rows = []
    for pair, pose in tqdm(pairs, desc="ablation", disable=not progress):
        for kind in modes:
            rows += run_pair(pair, kind, pose=pose, n_landmarks=n_landmarks, seed=seed)
    df = pd.DataFrame(rows)
    summary = summarize(df)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "ablation.csv") as fh:
        df.to_csv(fh, index=False)
    with atomic_write(out / "ablation.md") as fh:
        fh.write(_markdown(df, summary, started=started, elapsed=time.perf_counter() - t0))
    return df


def add_ablation_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``ablation`` to the ``workbench experiments`` subparsers."""
    p = subparsers.add_parser("ablation", help="the thesis' method, then our changes put back one at a time, "
                                               "against ground truth")
    p.add_argument("--out", default="reports", help="report folder (default: reports)")
    p.add_argument("--landmarks", nargs="+", default=list(LANDMARK_KINDS), choices=list(LANDMARK_KINDS))
    add_pair_arguments(p)
    p.set_defaults(func=cmd_ablation)
    return p


def cmd_ablation(args) -> int:
    df = run_ablation(out=args.out, landmark_modes=tuple(args.landmarks), shapes=args.shapes,
                      remeshes=tuple(args.remesh), poses=tuple(args.poses), n_landmarks=args.n_landmarks,
                      seed=args.seed)
    print(summarize(df).to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"wrote {args.out}/ablation.csv and {args.out}/ablation.md")
    return 0
