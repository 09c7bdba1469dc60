"""``reports/index.md``: one page linking every table and plot in ``reports/``, and ``workbench experiments all``.

:func:`write_index` lists what each experiment writes (:data:`ENTRIES`), one
line each: what it is and the command that makes it; files not there yet are
listed as "not yet generated (command)", files in ``reports/`` that no entry
names are listed at the end, and the machine's facts close the page.

:func:`cmd_all` runs the experiments in order through their Python entry
points -- correspondence, ablation, transfer, solvers, timing, figures, characters -- and then
writes the index; ``--quick`` runs each reduced (one shape, one remeshing,
small sizes) into ``reports/quick/`` unless ``--out`` says otherwise, so it
never overwrites the full reports.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from .._files import atomic_write

__all__ = ["Entry", "ENTRIES", "machine_facts", "write_index", "experiment_steps", "run_all",
           "add_all_parser", "cmd_all"]


@dataclass(frozen=True)
class Entry:
    """One file of the reports: where (relative to ``reports/``), what it is, which command makes it."""

    section: str
    path: str
    what: str
    command: str


_CORR = "workbench experiments correspondence"
_TRANSFER = "workbench experiments transfer"
_SOLVERS = "workbench experiments solvers"
_TIMING = "workbench experiments timing"
_FIGURES = "workbench experiments figures"
_CHARACTERS = "workbench experiments characters"
_ABLATION = "workbench experiments ablation"
_DENSE = "workbench experiments dense"
_BATCH = 'python -c "from workbench.batch import measure_batch; measure_batch(8)"'
_DEMO = "workbench demo"

#: every file the experiments write, in the order of the page
ENTRIES = (
    Entry("Correspondence", "correspondence.md", "our correspondence (default and fast preset) and its peers "
          "(closest point, two non-rigid ICPs) against the true positions on remeshed, moved MakeHuman variants: every run and medians", _CORR),
    Entry("Correspondence", "correspondence.csv", "the same, one row per pair, landmark kind and method", _CORR),
    Entry("Correspondence", "correspondence_posed.csv", "the same methods (and ours without its posing stage) "
          "on targets in a T-pose: the source's arms are 50 deg lower than the target's", _CORR),
    Entry("Correspondence", "correspondence_parts.csv", "every method's error per body part of the source "
          "(14 parts of MakeHuman's cmu_mb rig), per pair and landmark kind, rest and T-posed targets", _CORR),
    Entry("Correspondence", "correspondence_cumulative.png", "% of vertices below each error, per pair and method",
          _CORR),
    Entry("Correspondence", "ablation.md", "the thesis' method as written, then our changes put back one at a "
          "time on the same pairs and landmarks: what each departure from the thesis buys", _ABLATION),
    Entry("Correspondence", "ablation.csv", "the same, one row per pair, landmark kind and step", _ABLATION),
    Entry("Correspondence", "dense.md", "a dense target (a benchmark target subdivided to 785282 vertices, the "
          "same surface) fitted as it is and through its decimated copy: seconds, memory, error", _DENSE),
    Entry("Correspondence", "dense.csv", "the same as a table", _DENSE),
    Entry("Transfer", "transfer.md", "joints, bones, skin weights and deformation over the walk against the "
          "variants' true rigs, per skin method and orientation mode", _TRANSFER),
    Entry("Transfer", "transfer.csv", "the same, one row per pair and combination", _TRANSFER),
    Entry("Transfer", "transfer_mocap.csv", "the deformation over CMU's mocap clip 01_01 (when the shared test "
          "data is there), one row per pair and combination", _TRANSFER),
    Entry("Solvers", "solvers.md", "direct sparse solve against preconditioned and plain L-BFGS, per size", _SOLVERS),
    Entry("Solvers", "solvers.csv", "the same as a table", _SOLVERS),
    Entry("Solvers", "factorizations.md", "seconds to factorise and solve the body's operator (CHOLMOD, SuperLU, "
          "cholespy), per size", _SOLVERS),
    Entry("Solvers", "factorizations.csv", "the same as a table", _SOLVERS),
    Entry("Timing", "timing.md", "seconds per stage against vertex count (thesis Fig. 6.9 and 6.20): medians, "
          "spreads, fitted slopes, solver and peer comparison, machine", _TIMING),
    Entry("Timing", "timing.csv", "per size and stage: median, min, max, quartiles of the seconds", _TIMING),
    Entry("Timing", "timing_runs.csv", "every timed run: seconds per stage, solver counters, peak memory", _TIMING),
    Entry("Timing", "timing_solvers.csv", "nlopt L-BFGS against the direct solve, per size", _TIMING),
    Entry("Timing", "timing_peers.csv", "the correspondence peers' seconds and errors, per size", _TIMING),
    Entry("Timing", "timing_correspondence.png", "log-log seconds of the correspondence stages against vertices "
          "(Fig. 6.9)", _TIMING),
    Entry("Timing", "timing_transfer.png", "log-log seconds of the whole transfer against vertices (Fig. 6.20)",
          _TIMING),
    Entry("Batch", "batch.md", "one source onto 8 MakeHuman variants (`workbench batch --makehuman-variants 8`) on 2 "
          "Dask workers against the same run in one process: wall times, speed-up, load, and the check that both "
          "give the same outputs", _BATCH),
    Entry("Batch", "batch.csv", "the same per target: both runs' seconds and the largest output differences", _BATCH),
    Entry("Batch", "batch-runs/distributed/summary.md", "the batch command's own summary of the 2-worker run",
          _BATCH),
    Entry("Batch", "batch-runs/sequential/summary.md", "the batch command's own summary of the in-process run",
          _BATCH),
    Entry("Figures", "figures.md", "the thesis' figures (ch. 6) reproduced, each beside its numbers", _FIGURES),
    Entry("Figures", "figures/fig6_01_alignment.png", "Fig. 6.1-6.3: a transformed copy before / after the "
          "similarity alignment, and the correspondence's error", f"{_FIGURES} --only alignment"),
    Entry("Figures", "figures/fig6_04_face.png", "Fig. 6.4-6.6: the head onto another variant's decimated head, "
          "error map", f"{_FIGURES} --only face"),
    Entry("Figures", "figures/fig6_07_dissimilar.png", "Fig. 6.7-6.8: default body onto the muscular man on "
          "another topology: source, target, overlay, error map", f"{_FIGURES} --only dissimilar"),
    Entry("Figures", "figures/fig6_10_skeletons.png", "Fig. 6.10-6.11: the tall heavy man's skeleton and the one "
          "transferred onto the child", f"{_FIGURES} --only skeleton"),
    Entry("Figures", "figures/fig6_12_skeleton_truth.png", "Fig. 6.12-6.13: the transferred skeleton over "
          "MakeHuman's own child rig", f"{_FIGURES} --only skeleton"),
    Entry("Figures", "figures/fig6_14_poses.png", "Fig. 6.14-6.19: the walk on the demo's three targets at the "
          "same frames", f"{_FIGURES} --only poses"),
    Entry("Characters", "characters.md", "our correspondence and its peers onto a character made by another tool "
          "(CesiumMan), judged by the body parts of its own rig, with automatic landmarks", _CHARACTERS),
    Entry("Characters", "characters.csv", "the same, one row per character and method, with every part", _CHARACTERS),
    Entry("Demo", "demo/report.json", "the demo: MakeHuman's walk transferred onto three bodies, counts, quality "
          "and seconds per stage", _DEMO),
    Entry("Demo", "demo/source", "the source character (Collada, BVH, OBJ) and its PNG frames", _DEMO),
    Entry("Demo", "demo/tall_heavy_man", "the tall heavy man, rigged and animated, and its PNG frames", _DEMO),
    Entry("Demo", "demo/child", "the child, rigged and animated, and its PNG frames", _DEMO),
    Entry("Demo", "demo/muscular_man_notoes", "the muscular man on the notoes topology, rigged and animated",
          _DEMO),
)

_REPORT_SUFFIXES = (".md", ".csv", ".png", ".json")


def machine_facts() -> dict:
    """CPU, cores, RAM, Python, platform and library versions (:func:`workbench.experiments.timing.machine_facts`)."""
    from .timing import machine_facts as facts
    return facts()


def _when(path: Path) -> str:
    return _dt.datetime.fromtimestamp(path.stat().st_mtime).strftime("%Y-%m-%d %H:%M")


def _link(rel: str, path: Path) -> str:
    target = rel + ("/" if path.is_dir() else "")
    return f"[{target}]({target})"


def write_index(reports_dir="reports", *, runs=None) -> Path:
    """Write ``reports_dir/index.md`` and return its path.

    Parameters
    ----------
    reports_dir : path
        The report folder.
    runs : sequence of dict, optional, keyword-only
        Steps of a ``workbench experiments all`` run (``step``, ``seconds``,
        ``status``), listed in a section of their own.

    Notes
    -----
    A present file gets ``[path](path)``, its description, the time it was
    written and its command; a missing one "not yet generated (`command`)".
    Any other ``.md``/``.csv``/``.png``/``.json`` in the folder (and in
    ``figures/``) is listed under "Other files", so every table and plot is linked.
    """
    reports = Path(reports_dir)
    reports.mkdir(parents=True, exist_ok=True)
    lines = ["# Reports", "",
             "Every table and plot the experiments write, with what it is and the command that makes it. "
             "Generated by `workbench experiments all` (which runs them in order); any one command below "
             "remakes its own files, and this page is rewritten at the end of `all`.", ""]
    present, missing = 0, 0
    section = None
    for e in ENTRIES:
        if e.section != section:
            section = e.section
            lines += ["", f"## {section}", ""]
        p = reports / e.path
        if p.exists():
            present += 1
            lines.append(f"- {_link(e.path, p)} — {e.what}. Written {_when(p)}; `{e.command}`")
        else:
            missing += 1
            lines.append(f"- `{e.path}` — {e.what}. **Not yet generated** (`{e.command}`)")
    known = {e.path for e in ENTRIES} | {"index.md"}
    known_dirs = {e.path for e in ENTRIES if (reports / e.path).is_dir()}
    others = []
    for folder in (reports, reports / "figures"):
        if not folder.is_dir():
            continue
        for f in sorted(folder.iterdir()):
            rel = f.relative_to(reports).as_posix()
            if f.is_file() and f.suffix in _REPORT_SUFFIXES and rel not in known \
                    and not any(rel.startswith(d + "/") for d in known_dirs) \
                    and not (rel.startswith("figures/") and f.suffix == ".json"):
                others.append(rel)
    if others:
        lines += ["", "## Other files", ""]
        lines += [f"- [{rel}]({rel}) — written {_when(reports / rel)}" for rel in others]
    if runs:
        lines += ["", "## Last `workbench experiments all`", "", "| step | status | seconds |", "|---|---|---|"]
        lines += [f"| {r['step']} | {r['status']} | {r['seconds']:.1f} |" for r in runs]
    lines += ["", "## Machine", ""]
    lines += [f"- {k}: {v}" for k, v in machine_facts().items()]
    lines += ["", f"{present} files present, {missing} not yet generated. Index written "
                  f"{_dt.datetime.now().strftime('%Y-%m-%d %H:%M')}.", ""]
    path = reports / "index.md"
    with atomic_write(path) as fh:
        fh.write("\n".join(lines))
    return path


# ------------------------------------------------------------------ workbench experiments all
def _timing_step(out: Path, quick: bool):
    """The timing experiment's entry point, or None if the module does not (yet) provide one."""
    try:
        from . import timing
    except ImportError:
        return None
    fn = getattr(timing, "run_timing", None)
    if fn is None:
        return None
    if quick:
        return lambda: fn(sizes=(1000, 2000), repeats=1, workers=0, out=out, solvers=False, peers=(),
                          warmup=False, progress=False)
    return lambda: fn(out=out)


def experiment_steps(out, *, quick: bool = False) -> list:
    """``[(name, callable or None), ...]``: the experiments of ``workbench experiments all``, in order.

    ``None`` marks a step that cannot run here (it is skipped with a note saying why): the timing
    step without its entry point, the characters step without any of their files.
    With `quick`: correspondence, ablation and transfer on the child decimated only
    (truth landmarks; our method and the closest-point baseline; the thesis'
    skin), solvers at 5000 vertices, the dense target subdivided once (the child's, true landmarks,
    a copy of 20000 vertices), timing at 1000 and 2000 vertices once,
    the figures at the small size.
    """
    from . import ablation, correspondence, dense, figures, solvers
    from . import transfer as transfer_bench

    out = Path(out)
    if quick:
        steps = [
            ("correspondence", lambda: correspondence.run_benchmark(
                out=out, methods=("workbench", "closest"), landmark_modes=("truth",), shapes=("child",),
                remeshes=("decimate",), poses=(), progress=False)),
            ("ablation", lambda: ablation.run_ablation(
                out=out, landmark_modes=("truth",), shapes=("child",), remeshes=("decimate",), poses=(),
                progress=False)),
            ("transfer", lambda: transfer_bench.run_benchmark(
                out=out, shapes=("child",), remeshes=("decimate",), correspondences=("ours",),
                skin_methods=("thesis",), orientations=("fit",), progress=False, mocap=None)),
            ("solvers", lambda: solvers.run_benchmark(out=out, sizes=(5000,))),
            ("dense", lambda: dense.run_dense(out=out, shape="child", subdivisions=1, limits=(None, 20_000),
                                              landmark_modes=("truth",))),
        ]
    else:
        steps = [("correspondence", lambda: correspondence.run_benchmark(out=out)),
                 ("ablation", lambda: ablation.run_ablation(out=out)),
                 ("transfer", lambda: transfer_bench.run_benchmark(out=out)),
                 ("solvers", lambda: solvers.run_benchmark(out=out)),
                 ("dense", lambda: dense.run_dense(out=out))]
    steps.append(("timing", _timing_step(out, quick)))
    steps.append(("figures", lambda: figures.run_figures(size="small" if quick else "full", out=out,
                                                         progress=False)))
    steps.append(("characters", _characters_step(out, quick)))
    return steps


#: Why :func:`experiment_steps` gives a step as None, by the step's name.
_SKIP_REASONS = {"timing": "no entry point (workbench.experiments.timing.run_timing)",
                 "characters": "none of the third-party characters' files is on this machine "
                               "(experiments.characters.default_testdata())"}


def _characters_step(out: Path, quick: bool):
    """The third-party characters' step, or None (skipped) when their files are not on this machine."""
    from . import characters
    folder = characters.default_testdata()
    if not any((folder / c.file).exists() for c in characters.CHARACTERS):
        return None
    methods = ("workbench", "closest") if quick else characters.METHODS
    return lambda: characters.run_characters(out=out, testdata=folder, methods=methods)


def run_all(out=None, *, quick: bool = False, keep_going: bool = True) -> list:
    """Run every experiment in order, then :func:`write_index`; returns the steps' records.

    Parameters
    ----------
    out : path, optional
        The report folder (default ``reports``, with `quick` ``reports/quick``).
    quick : bool, keyword-only
        The reduced run of :func:`experiment_steps`.
    keep_going : bool, keyword-only
        A failing step is recorded (``status`` starts with ``failed``) and the
        others still run; with False the first failure is raised (after the
        index is written).

    Returns
    -------
    list of dict
        ``step``, ``status`` (``ok``, ``skipped: ...``, ``failed: ...``), ``seconds``.
    """
    out = Path(out if out is not None else ("reports/quick" if quick else "reports"))
    out.mkdir(parents=True, exist_ok=True)
    runs, error = [], None
    for name, step in experiment_steps(out, quick=quick):
        t0 = time.perf_counter()
        if step is None:
            reason = _SKIP_REASONS.get(name, "its entry point is missing")
            runs.append({"step": name, "status": f"skipped: {reason}", "seconds": 0.0})
            print(f"[all] {name}: skipped, {reason}", flush=True)
            continue
        print(f"[all] {name} ...", flush=True)
        try:
            step()
            status = "ok"
        except Exception as exc:              # keep going: one broken experiment must not hide the others
            status = f"failed: {type(exc).__name__}: {exc}"
            traceback.print_exc()
            if not keep_going:
                error = exc
        runs.append({"step": name, "status": status, "seconds": time.perf_counter() - t0})
        print(f"[all] {name}: {status} ({runs[-1]['seconds']:.1f} s)", flush=True)
        if error is not None:
            break
    path = write_index(out, runs=runs)
    print(f"[all] wrote {path}", flush=True)
    if error is not None:
        raise error
    return runs


def add_all_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``all`` to the ``workbench experiments`` subparsers (``set_defaults(func=cmd_all)``)."""
    p = subparsers.add_parser("all", help="every experiment in order (correspondence, ablation, transfer, solvers, "
                                          "timing, figures, characters), then reports/index.md")
    p.add_argument("--out", default=None, help="report folder (default: reports; with --quick: reports/quick)")
    p.add_argument("--quick", action="store_true", help="a reduced run: one shape, one remeshing, small sizes "
                                                        "(minutes, not hours)")
    p.set_defaults(func=cmd_all)
    return p


def cmd_all(args) -> int:
    """Run :func:`run_all` from parsed arguments; 0 if every step ran, 1 if one failed."""
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")          # the figures are files: never open a window
    runs = run_all(args.out, quick=args.quick)
    for r in runs:
        print(f"  {r['step']:<15} {r['status']:<10} {r['seconds']:8.1f} s")
    return 1 if any(r["status"].startswith("failed") for r in runs) else 0
