"""Running many independent jobs on Dask distributed, each failure isolated.

:func:`run_tasks` maps a function over items on a Dask cluster: a
``LocalCluster`` of worker processes by default, or an existing scheduler
(``scheduler="tcp://host:8786"``). Each item runs in a worker; an exception
(or a worker that dies) is recorded for that item and the others finish.
Results come back in the items' order as :class:`Outcome` objects, with a
progress bar while they arrive. ``n_workers=0`` runs everything in this
process, one after the other: the reference the distributed run must match.

The batch transfer (``workbench batch``) and the experiments' sweeps use this
path.

:func:`batch_transfer` transfers one source character onto many target
meshes, one task per target: the worker reads the target, runs
:func:`workbench.transfer.transfer` and writes ``out/<target>/``; the
summary (one row per target: success, error, counts, seconds per stage,
worker) goes to ``out/summary.csv`` and ``out/summary.md``. The results are
those of each target run alone (same landmarks, same parameters):
:func:`compare_outputs` checks two output folders against each other.
:func:`add_batch_parser` and :func:`cmd_batch` make the ``workbench batch``
subcommand; :func:`measure_batch` writes ``reports/batch.md``.

Scripts that start a local cluster (``n_workers > 0``) must guard their
top level with ``if __name__ == "__main__":``: Dask spawns its workers,
which re-import the main module.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from .errors import WorkbenchError
from .threads import worker_env

__all__ = ["Outcome", "run_tasks", "SourceSpec", "batch_transfer", "load_target", "compare_outputs",
           "makehuman_variants", "add_batch_parser", "cmd_batch", "run_batch_args", "numpy_friendly_workers",
           "STAGES"]


@dataclass(frozen=True)
class Outcome:
    """What became of one item.

    Attributes
    ----------
    label : str
        The item's name.
    ok : bool
        Whether the function returned.
    value : object
        Its return value (None on failure).
    error : str or None
        ``"ExceptionType: message"`` on failure.
    seconds : float
        Time spent in the function (in the worker).
    worker : str
        Where it ran (``"local"`` in process).
    """

    label: str
    ok: bool
    value: Any
    error: str | None
    seconds: float
    worker: str


def _call(fn: Callable, item: Any) -> tuple:
    """Run ``fn(item)`` and report instead of raising (executed in the worker)."""
    t0 = time.perf_counter()
    where = f"pid {os.getpid()}"
    try:
        return True, fn(item), None, time.perf_counter() - t0, where
    except Exception as exc:                       # isolate: one bad item must not stop the batch
        msg = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, WorkbenchError):
            msg += "\n" + "".join(traceback.format_exception(exc)[-3:]).rstrip()
        return False, None, msg, time.perf_counter() - t0, where


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc=desc, disable=not enabled)


def run_tasks(fn: Callable, items: Sequence, *, labels: Sequence[str] | None = None, scheduler: str | None = None,
              n_workers: int = 2, threads_per_worker: int = 1, progress: bool = True,
              desc: str = "tasks", memory_limit: str | None = "auto") -> list[Outcome]:
    """Map `fn` over `items` on Dask distributed, isolating failures.

    Parameters
    ----------
    fn : callable
        A picklable (module-level) function of one item.
    items : sequence
        The inputs (picklable).
    labels : sequence of str, keyword-only, optional
        Names for the items (default ``str(item)``).
    scheduler : str, keyword-only, optional
        Address of a running Dask scheduler; default: start a ``LocalCluster``.
    n_workers : int, keyword-only
        Worker processes of the local cluster; ``0`` runs in this process, sequentially.
    threads_per_worker : int, keyword-only
        Threads per worker (1: the numerical libraries use their own threads). The
        local cluster's workers share the cores for those: each sets ``IGL_NUM_THREADS``
        and ``WORKBENCH_NUM_THREADS`` to ``cores // n_workers`` unless this process's
        environment has them (:func:`workbench.threads.worker_env`).
    progress : bool, keyword-only
        Show a progress bar (tqdm.auto: a widget in notebooks, text in a terminal).
    desc : str, keyword-only
        The progress bar's label.
    memory_limit : str, keyword-only, optional
        Per-worker memory limit of the local cluster (Dask's syntax).

    Returns
    -------
    list of Outcome
        In the order of `items`.

    Examples
    --------
    >>> [o.value for o in run_tasks(abs, [-1, 2], n_workers=0, progress=False)]
    [1, 2]
    """
    items = list(items)
    labels = [str(x) for x in items] if labels is None else [str(x) for x in labels]
    if len(labels) != len(items):
        raise WorkbenchError(f"run_tasks: {len(labels)} labels for {len(items)} items")
    if not callable(fn):
        raise WorkbenchError("run_tasks: fn must be callable")
    n_workers = int(n_workers)
    if n_workers < 0:
        raise WorkbenchError(f"run_tasks: n_workers must be >= 0, got {n_workers}")
    if scheduler is None and n_workers == 0:
        out = []
        with _progress(len(items), desc, progress) as bar:
            for item, label in zip(items, labels):
                ok, value, error, seconds, _ = _call(fn, item)
                out.append(Outcome(label, ok, value, error, seconds, "local"))
                bar.update(1)
        return out

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        # no dashboard; the scheduler's remaining HTTP routes on a free port, not 8787 (no warning when
        # another cluster runs)
        # each worker gets its share of the cores for libigl's and our own threads (workbench.threads)
        with numpy_friendly_workers():           # no MALLOC_TRIM_THRESHOLD_: 1.8x slower numpy otherwise
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR, memory_limit=memory_limit,
                                   scheduler_kwargs={"dashboard_address": ":0"}, env=worker_env(n_workers))
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise WorkbenchError(f"run_tasks: cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        futures = [client.submit(_call, fn, item, key=f"workbench-{k}-{label}", pure=False)
                   for k, (item, label) in enumerate(zip(items, labels))]
        index = {f.key: k for k, f in enumerate(futures)}
        results: list = [None] * len(items)
        with _progress(len(items), desc, progress) as bar:
            for fut in as_completed(futures):
                k = index[fut.key]
                try:
                    ok, value, error, seconds, where = fut.result()
                    results[k] = Outcome(labels[k], ok, value, error, seconds, where)
                except Exception as exc:            # the worker died or the result could not travel
                    results[k] = Outcome(labels[k], False, None, f"{type(exc).__name__}: {exc}", float("nan"),
                                         "lost")
                bar.update(1)
        return results
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ============================================================== batch transfer
# One source character onto many targets, each target in a Dask worker (``workbench batch``).

_MESH_SUFFIXES = (".obj", ".dae")
_SUMMARY_FILES = ("summary.csv", "summary.md")
#: the stages of TransferResult.timings, in order, as summary columns ``seconds_<stage>``
STAGES = ("landmarks", "alignment", "posing", "fairing", "reference", "fitting", "final_model", "joints", "orientation",
          "motion", "skin", "assemble")


@dataclass(frozen=True)
class SourceSpec:
    """A source character given by files (what ``workbench transfer --source`` reads).

    Parameters
    ----------
    dae : str or PathLike
        A skinned Collada file.
    skeleton, motion : str or PathLike, optional
        BVH files (see :func:`workbench.io.load_source`).
    motion_names : dict of str to str, optional
        ``{source joint: motion joint}`` where a mocap clip's names differ.

    Notes
    -----
    A spec travels to the workers instead of the character: each worker
    process reads the files once (cached by path, size and modification time).
    """

    dae: str | os.PathLike
    skeleton: str | os.PathLike | None = None
    motion: str | os.PathLike | None = None
    motion_names: dict | None = None

    def paths(self) -> list:
        """The files read, as absolute ``Path`` objects (``dae`` first)."""
        from pathlib import Path
        return [Path(p).absolute() for p in (self.dae, self.skeleton, self.motion) if p is not None]

    def check(self) -> None:
        """Raise WorkbenchError if one of the files does not exist."""
        for p in self.paths():
            if not p.is_file():
                raise WorkbenchError("no such file", path=p)

    def load(self):
        """The :class:`~workbench.model.Character` (via :func:`workbench.io.load_source`), in its bind pose."""
        self.check()
        key = tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in self.paths())
        key += (tuple(sorted((self.motion_names or {}).items())),)
        return _load_source_cached(key, *[str(p) if p is not None else None
                                          for p in (self.dae, self.skeleton, self.motion)],
                                   motion_names=self.motion_names)


def _load_source_cached(key, dae, skeleton, motion, *, motion_names=None):
    cache = _SOURCE_CACHE
    if key not in cache:
        from .io import load_source
        cache.clear()                                   # one source a process is enough
        cache[key] = load_source(dae, skeleton=skeleton, motion=motion, motion_names=motion_names)
    return cache[key]


_SOURCE_CACHE: dict = {}


def load_target(path) -> "Mesh":  # noqa: F821 (model.Mesh, imported lazily)
    """A target mesh from ``.obj``/``.dae``, named after the file's stem when the file gives no name.

    What the batch's workers read, and what ``workbench transfer --target`` reads.

    Returns
    -------
    Mesh
        ``V : (m, 3) float64``, ``F : (k, 3) int64``.
    """
    import dataclasses
    from pathlib import Path

    from .io import load_mesh

    mesh = load_mesh(path)
    if not mesh.name:
        mesh = dataclasses.replace(mesh, name=Path(path).stem)
    return mesh


def _safe_stem(name: str) -> str:
    import re
    s = re.sub(r"[^0-9A-Za-z._-]+", "_", str(name)).strip("._")
    return s or "target"


@dataclass(frozen=True)
class _Job:
    """One target of a batch: everything a worker needs (small and picklable, but for a Character source)."""

    stem: str
    source: Any                 # Character or SourceSpec
    target: Any                 # absolute Path or Mesh
    landmarks: Any              # "auto" or absolute Path
    outdir: Any                 # absolute Path
    params: dict
    cache: Any
    overwrite: bool


def _peak_mb() -> float:
    try:
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0     # kB on Linux
    except (ImportError, OSError):                                                # pragma: no cover
        return float("nan")


def _run_target(job: _Job) -> dict:
    """Load, transfer, save one target (runs in a worker); returns the report and the output paths."""
    from pathlib import Path

    from .model import Mesh
    from .transfer import transfer

    t0, c0 = time.perf_counter(), time.process_time()
    source = job.source.load() if isinstance(job.source, SourceSpec) else job.source
    inputs = list(job.source.paths()) if isinstance(job.source, SourceSpec) else []
    if isinstance(job.target, Mesh):
        target = job.target
    else:
        target = load_target(job.target)
        inputs.append(job.target)
    landmarks = job.landmarks
    if not (isinstance(landmarks, str) and landmarks == "auto"):
        if not Path(landmarks).is_file():
            raise WorkbenchError(f"no landmark file for target {job.stem!r}", path=landmarks)
        inputs.append(landmarks)
    t1 = time.perf_counter()
    r = transfer(source, target, landmarks=landmarks, cache=job.cache, **job.params)
    t2 = time.perf_counter()
    paths = r.save(job.outdir, overwrite=job.overwrite, inputs=inputs)
    t3 = time.perf_counter()
    return {"report": r.report(), "paths": {k: str(p) for k, p in paths.items()},
            "seconds_load": t1 - t0, "seconds_transfer": t2 - t1, "seconds_save": t3 - t2,
            "cpu_seconds": time.process_time() - c0, "peak_mb": _peak_mb()}


def _collect_targets(targets) -> list:
    """``[(stem, Path or Mesh)]`` from a folder, or a list of paths / meshes."""
    from pathlib import Path

    from .model import Mesh

    if isinstance(targets, (str, os.PathLike)) and Path(targets).is_dir():
        folder = Path(targets)
        items = sorted((p for p in folder.iterdir()
                        if p.is_file() and p.suffix.lower() in _MESH_SUFFIXES and not p.name.startswith(".")),
                       key=lambda p: p.name)
        if not items:
            raise WorkbenchError("no .obj or .dae file in the targets folder", path=folder)
    elif isinstance(targets, (str, os.PathLike, Mesh)):
        items = [targets]
    else:
        items = list(targets)
        if not items:
            raise WorkbenchError("batch: no targets given")
    out = []
    for k, t in enumerate(items):
        if isinstance(t, Mesh):
            out.append((_safe_stem(t.name or f"target{k}"), t))
        elif isinstance(t, (str, os.PathLike)):
            p = Path(t).absolute()
            if p.is_dir():
                raise WorkbenchError("a target is a folder; give a folder alone, or files", path=p)
            out.append((p.stem, p))
        else:
            raise WorkbenchError(f"batch: a target must be a path or a Mesh, got {type(t).__name__}")
    stems = [s for s, _ in out]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise WorkbenchError(f"batch: several targets would write to the same folder: {dup}")
    return out


def _check_source(source):
    from pathlib import Path

    from .model import Character

    if isinstance(source, SourceSpec):
        source.check()
        return source
    if isinstance(source, Character):
        return source
    if isinstance(source, (str, os.PathLike)) and Path(source).suffix.lower() == ".dae":
        spec = SourceSpec(source)
        spec.check()
        return spec
    raise WorkbenchError(f"batch: source must be a Character, a SourceSpec or a .dae path, got {source!r:.80}")


def _summary_rows(jobs: list, outcomes: list) -> "pd.DataFrame":  # noqa: F821
    import pandas as pd

    from .pipeline import stage_seconds

    rows = []
    for job, o in zip(jobs, outcomes):
        row = {"target": job.stem, "ok": bool(o.ok), "error": o.error.splitlines()[0] if o.error else "",
               "vertices": None, "faces": None, "landmarks": None, "seconds": float(o.seconds),
               "seconds_load": float("nan"), "seconds_transfer": float("nan"), "seconds_save": float("nan"),
               "cpu_seconds": float("nan")}
        row.update({f"seconds_{s}": float("nan") for s in STAGES})
        row.update({"residual_mean": float("nan"), "out": str(job.outdir), "worker": o.worker,
                    "peak_mb": float("nan"), "error_detail": o.error or ""})
        if o.ok:
            v = o.value
            rep = v["report"]
            row.update(vertices=rep["target_vertices"], faces=rep["target_faces"], landmarks=rep["landmarks"],
                       seconds_load=v["seconds_load"], seconds_transfer=v["seconds_transfer"],
                       seconds_save=v["seconds_save"], cpu_seconds=v["cpu_seconds"], peak_mb=v["peak_mb"],
                       residual_mean=rep["quality"]["correspondence_residual_mean"])
            for stage, sec in stage_seconds(rep["seconds"]).items():      # a refit's added to its stage's
                row[f"seconds_{stage.replace(' ', '_')}"] = sec
        rows.append(row)
    df = pd.DataFrame(rows)
    for c in ("vertices", "faces", "landmarks"):
        df[c] = df[c].astype("Int64")
    return df


SUMMARY_COLUMNS = ("target", "ok", "vertices", "seconds", "seconds_landmarks", "seconds_fairing",
                   "seconds_fitting", "seconds_joints", "seconds_skin", "seconds_save", "worker", "error")


def summary_markdown(df, *, title: str = "Batch transfer", notes: Sequence[str] = ()) -> str:
    """The summary as a markdown page: one table row per target, then the failures in full.

    Parameters
    ----------
    df : pandas.DataFrame
        As returned by :func:`batch_transfer`.
    title : str, keyword-only
    notes : sequence of str, keyword-only
        Lines written under the title.
    """
    from .experiments.tables import markdown_table

    t = df[list(SUMMARY_COLUMNS)].copy()
    t["error"] = t["error"].str.replace("|", "\\|", regex=False).str.slice(0, 120)
    lines = [f"# {title}", ""] + [f"{n}  " for n in notes] + ([""] if notes else [])
    lines.append(f"{int(df.ok.sum())} of {len(df)} targets transferred; seconds are measured in the worker "
                 "(`seconds`: load + transfer + save).")
    lines += ["", markdown_table(t)]
    bad = df[~df.ok]
    if len(bad):
        lines += ["## Failures", ""]
        for r in bad.itertuples():
            lines += [f"- **{r.target}**:", "", "  ```", *[f"  {s}" for s in r.error_detail.splitlines()],
                      "  ```", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_summary(df, out, *, title: str = "Batch transfer", notes: Sequence[str] = ()) -> dict:
    """Write ``out/summary.csv`` and ``out/summary.md`` atomically; return their paths."""
    from pathlib import Path

    from ._files import atomic_write

    out = Path(out)
    with atomic_write(out / "summary.csv", newline="") as fh:
        df.to_csv(fh, index=False)
    with atomic_write(out / "summary.md") as fh:
        fh.write(summary_markdown(df, title=title, notes=notes))
    return {"csv": out / "summary.csv", "md": out / "summary.md"}


_TRIM = "MALLOC_TRIM_THRESHOLD_"


@contextlib.contextmanager
def numpy_friendly_workers():
    """Start local Dask workers without ``MALLOC_TRIM_THRESHOLD_`` in their environment (``with`` block).

    Dask's nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` in the environment of
    the worker processes it spawns (``distributed.nanny.pre-spawn-environ``).
    Setting any glibc malloc threshold turns off glibc's dynamic mmap
    threshold, so every array above 128 kB is mapped and unmapped afresh:
    one MakeHuman transfer then takes 13x the page faults, sys time
    0.7 -> 3.8 s, wall 8.4 -> 15.5 s (measured alone on this machine). Inside
    this block the nanny does not set it, and a value left in this process's
    environment by an earlier nanny (it writes the variables into
    ``os.environ`` before spawning) is hidden from the new workers. The
    block affects clusters started inside it, not running workers behind a
    scheduler address.
    """
    import dask

    default = str(dask.config.get(f"distributed.nanny.pre-spawn-environ.{_TRIM}", default=65536))
    saved = os.environ.get(_TRIM)
    if saved == default:
        del os.environ[_TRIM]
    try:
        with dask.config.set({f"distributed.nanny.pre-spawn-environ.{_TRIM}": None}):
            yield
    finally:
        if saved == default:
            os.environ[_TRIM] = saved


def batch_transfer(source, targets, out, *, landmarks="auto", scheduler: str | None = None, n_workers: int = 2,
                   params: dict | None = None, cache: bool | str | os.PathLike = True, overwrite: bool = False,
                   progress: bool = True):
    """Transfer one source character onto many target meshes, one target per Dask task.

    Each target runs :func:`workbench.transfer.transfer` in a worker (via
    :func:`run_tasks`): the worker reads the target, transfers, and writes
    ``out/<target stem>/`` with :meth:`TransferResult.save` (``character.dae``,
    ``.bvh``, ``.obj``, ``new_source.obj``, ``landmarks.json``, ``report.json``).
    A target that fails (unreadable file, degenerate mesh, missing landmark
    file, a stage that does not converge...) is a row with its error; the
    others finish. The results are those of calling ``transfer`` on each target
    alone with the same landmarks and parameters.

    Parameters
    ----------
    source : Character, SourceSpec or path
        The rigged source: a :class:`~workbench.model.Character` (sent to each
        task), a :class:`SourceSpec` (files read once per worker process), or
        a ``.dae`` path (``SourceSpec(path)``).
    targets : path, or sequence of paths or Mesh
        A folder (every ``.obj``/``.dae`` in it, sorted by name, hidden files
        skipped) or a list of mesh files / :class:`~workbench.model.Mesh`
        objects. A file's stem (a mesh's name, characters other than letters,
        digits, ``._-`` replaced by ``_``) names its output folder and its landmark file.
    out : str or PathLike
        The output folder: ``out/<stem>/`` per target, ``out/summary.csv``,
        ``out/summary.md``.
    landmarks : "auto" or path, keyword-only
        ``"auto"`` (automatic landmarks), or a folder holding ``<stem>.json``
        for every target (a missing file fails that target only).
    scheduler : str, keyword-only, optional
        Address of a running Dask scheduler; default a ``LocalCluster``.
    n_workers : int, keyword-only
        Worker processes of the local cluster (``0``: sequentially, in this process).
    params : dict, keyword-only, optional
        Stage parameters for :func:`~workbench.transfer.transfer` (checked here, before anything runs).
    cache : bool or path, keyword-only
        The stage cache (a path must be visible to the workers).
    overwrite : bool, keyword-only
        Replace existing non-empty target folders and summary files.
    progress : bool, keyword-only
        Show a progress bar.

    Returns
    -------
    pandas.DataFrame
        One row per target, in the targets' order: ``target``, ``ok``, ``error``
        (first line), ``vertices``, ``faces``, ``landmarks``, ``seconds`` (in the
        worker: load + transfer + save), ``seconds_load``, ``seconds_transfer``,
        ``seconds_save``, ``cpu_seconds`` (CPU time of the worker process over
        the task, all its threads: below ``seconds`` when the machine is busy),
        ``seconds_<stage>`` for each of :data:`STAGES`,
        ``residual_mean`` (correspondence), ``out`` (the folder), ``worker``,
        ``peak_mb`` (the worker process's peak resident memory so far) and
        ``error_detail`` (the whole message).

    Raises
    ------
    WorkbenchError
        Before anything runs: a missing source file, no targets, two targets
        with one stem, unknown parameters, an existing output without `overwrite`,
        an unreachable scheduler.
    """
    from pathlib import Path

    from .transfer import TransferPipeline

    source = _check_source(source)
    items = _collect_targets(targets)
    params = dict(params or {})
    TransferPipeline(cache=False, **params)                      # unknown / bad parameters fail here
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise WorkbenchError("output path exists and is not a directory", path=out)
    if isinstance(landmarks, str) and landmarks == "auto":
        lm_dir = None
    elif isinstance(landmarks, (str, os.PathLike)):
        lm_dir = Path(landmarks).absolute()
        if not lm_dir.is_dir():
            raise WorkbenchError("landmarks: expected 'auto' or a folder of <target>.json files", path=lm_dir)
    else:
        raise WorkbenchError(f"batch: landmarks must be 'auto' or a folder, got {type(landmarks).__name__}")
    if not overwrite:
        busy = [s for s, _ in items if (out / s).is_dir() and any((out / s).iterdir())]
        busy += [n for n in _SUMMARY_FILES if (out / n).exists()]
        if busy:
            raise WorkbenchError(f"batch: {busy[:4]}{' ...' if len(busy) > 4 else ''} already exist in the "
                                 "output folder (pass overwrite=True / --overwrite to replace them)", path=out)
    if cache is not True and cache is not False:
        cache = str(Path(cache).absolute())
    jobs = [_Job(stem, source, target, "auto" if lm_dir is None else lm_dir / f"{stem}.json", out / stem,
                 params, cache, bool(overwrite)) for stem, target in items]
    with numpy_friendly_workers():
        outcomes = run_tasks(_run_target, jobs, labels=[j.stem for j in jobs], scheduler=scheduler,
                             n_workers=n_workers, progress=progress, desc="batch transfer")
    df = _summary_rows(jobs, outcomes)
    out.mkdir(parents=True, exist_ok=True)
    write_summary(df, out, notes=[f"workers: {'local, sequential' if scheduler is None and n_workers == 0 else scheduler or f'LocalCluster of {n_workers}'}"])
    return df


# ============================================================ checking outputs
def output_arrays(folder) -> dict:
    """The arrays of one saved transfer (``<folder>/character.dae`` and ``new_source.obj``), read back.

    Returns
    -------
    dict of str to ndarray
        ``vertices (m, 3)`` the target mesh, ``weights (m, J)`` dense skin,
        ``joints (J, 3)`` rest positions, ``joints_motion (frames, J, 3)``,
        ``rotations (frames, J, 3, 3)`` and ``translations (frames, J, 3)``
        the local motion, ``new_source (n, 3)``.
    """
    from pathlib import Path

    from .io.collada import read_collada
    from .io.obj import read_obj
    from .skinning import joint_positions

    folder = Path(folder)
    c = read_collada(folder / "character.dae")
    arrays = {"vertices": np.asarray(c.mesh.V), "weights": c.skin.dense(),
              "joints": joint_positions(c.skeleton), "new_source": np.asarray(read_obj(folder / "new_source.obj").V)}
    if c.motion is not None:
        arrays.update(joints_motion=joint_positions(c.skeleton, c.motion), rotations=np.asarray(c.motion.rotations),
                      translations=np.asarray(c.motion.translations))
    return arrays


def result_arrays(result) -> dict:
    """The same arrays as :func:`output_arrays`, from a :class:`~workbench.transfer.TransferResult` in memory."""
    from .skinning import joint_positions

    c = result.character
    arrays = {"vertices": np.asarray(c.mesh.V), "weights": c.skin.dense(), "joints": joint_positions(c.skeleton),
              "new_source": np.asarray(result.new_source.V)}
    if c.motion is not None:
        arrays.update(joints_motion=joint_positions(c.skeleton, c.motion), rotations=np.asarray(c.motion.rotations),
                      translations=np.asarray(c.motion.translations))
    return arrays


def max_differences(a: dict, b: dict) -> dict:
    """``{name: max |a - b|}`` over the arrays both hold (inf where the shapes differ)."""
    out = {}
    for k in a:
        if k in b:
            x, y = np.asarray(a[k]), np.asarray(b[k])
            out[k] = float(np.abs(x - y).max()) if x.shape == y.shape and x.size else (0.0 if x.shape == y.shape
                                                                                       else float("inf"))
    return out


_COMPARED_FILES = ("character.dae", "character.bvh", "character.obj", "new_source.obj", "landmarks.json")


def _comparable_bytes(path) -> bytes | None:
    """A file's bytes, Collada's ``<created>``/``<modified>`` dates blanked; None if there is no file."""
    import re
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        return None
    data = path.read_bytes()
    if path.suffix.lower() == ".dae":
        data = re.sub(rb"<(created|modified)>[^<]*</\1>", rb"<\1/>", data)
    return data


def compare_outputs(a, b, stems: Sequence[str] | None = None):
    """Compare two batch output folders target by target: files byte for byte, arrays read back.

    Parameters
    ----------
    a, b : str or PathLike
        Output folders of :func:`batch_transfer` (or folders holding
        ``<stem>/character.dae`` etc.).
    stems : sequence of str, optional
        The targets to compare (default: the folders present in both that hold a ``character.dae``).

    Returns
    -------
    pandas.DataFrame
        One row per target: ``target``, ``files_identical`` (every output
        but ``report.json``, whose seconds differ, byte for byte but the dates
        in the Collada header), and ``max_<array>`` for the
        arrays of :func:`output_arrays` (``max_weights``, ``max_joints``,
        ``max_joints_motion``, ``max_rotations``, ``max_translations``,
        ``max_new_source``, ``max_vertices``).
    """
    from pathlib import Path

    import pandas as pd

    a, b = Path(a), Path(b)
    if stems is None:
        stems = sorted(p.name for p in a.iterdir() if (p / "character.dae").is_file() and
                       (b / p.name / "character.dae").is_file())
    rows = []
    for s in stems:
        same = all(_comparable_bytes(a / s / f) == _comparable_bytes(b / s / f) for f in _COMPARED_FILES)
        d = max_differences(output_arrays(a / s), output_arrays(b / s))
        rows.append({"target": s, "files_identical": same, **{f"max_{k}": v for k, v in d.items()}})
    return pd.DataFrame(rows)


# ====================================================== MakeHuman variants (demo data)
#: the grid after the presets: gender x weight x height x age x muscle (first values vary slowest)
_GRID = (("gender", (0.0, 1.0)), ("weight", (0.2, 0.8)), ("height", (0.35, 0.65)), ("age", (0.35, 0.75)),
         ("muscle", (0.3, 0.7)))


def makehuman_shapes(n: int) -> dict:
    """``n`` MakeHuman shapes by name: the :data:`~workbench.assets.makehuman.PRESETS`, then a grid.

    The grid crosses gender (0, 1), weight (0.2, 0.8), height (0.35, 0.65),
    age (0.35, 0.75) and muscle (0.3, 0.7): 32 shapes, so ``n <= 37``.
    Deterministic: the same names and shapes for the same `n`.
    """
    import itertools

    from .assets import makehuman as mh

    n = int(n)
    grid = list(itertools.product(*[v for _, v in _GRID]))
    if not 1 <= n <= len(mh.PRESETS) + len(grid):
        raise WorkbenchError(f"makehuman variants: n must be in 1..{len(mh.PRESETS) + len(grid)}, got {n}")
    shapes = dict(list(mh.PRESETS.items())[:n])
    for values in grid[:max(0, n - len(mh.PRESETS))]:
        kw = {k: v for (k, _), v in zip(_GRID, values)}
        name = "grid_" + "_".join(f"{k[0]}{round(100 * v):02d}" for k, v in kw.items())
        shapes[name] = mh.Shape(**kw)
    return shapes


def makehuman_variants(n: int, folder, *, fraction: float = 0.4, overwrite: bool = False) -> list:
    """Write ``n`` MakeHuman body variants as OBJ files into `folder` (built aside, moved into place).

    Parameters
    ----------
    n : int
        How many (see :func:`makehuman_shapes`).
    folder : str or PathLike
    fraction : float, keyword-only
        Decimate each body (13380 vertices) to this fraction of its faces
        (libigl qslim), so that the targets do not share the source's topology;
        ``1`` keeps the base topology.
    overwrite : bool, keyword-only
        Replace a non-empty `folder`.

    Returns
    -------
    list of Path
        ``folder/<name>.obj``, in the order of :func:`makehuman_shapes`.
    """
    import dataclasses
    from pathlib import Path

    from ._files import atomic_directory
    from .assets import makehuman as mh
    from .experiments.datasets import decimate
    from .io.obj import write_obj

    if not 0 < float(fraction) <= 1:
        raise WorkbenchError(f"makehuman variants: fraction must be in (0, 1], got {fraction}")
    shapes = makehuman_shapes(n)
    folder = Path(folder)
    with atomic_directory(folder, overwrite=overwrite) as tmp:
        for name, shape in shapes.items():
            mesh = mh.load_body_mesh(shape)
            if fraction < 1:
                mesh = decimate(mesh, float(fraction))[0]
            write_obj(tmp / f"{name}.obj", dataclasses.replace(mesh, name=name))
    return [folder / f"{name}.obj" for name in shapes]


def makehuman_source(motion: str = "walk"):
    """MakeHuman's default character (``Shape()``, ``default`` rig) with a generated motion."""
    from .assets import makehuman as mh
    from .assets.motions import generate_motion

    c = mh.load_character("default", shape=mh.Shape())
    return c.with_motion(generate_motion(c.skeleton, motion))


# ======================================================================== CLI
def add_source_arguments(p, *, required: bool) -> None:
    """The rigged source's options, shared by ``workbench transfer`` and ``workbench batch``:
    ``--source`` (a skinned Collada file), ``--skeleton``, ``--motion`` and ``--motion-names``."""
    p.add_argument("--source", required=required, default=None,
                   help="the rigged source: a skinned Collada file (.dae)")
    p.add_argument("--skeleton", default=None, help="a BVH with the source's hierarchy and motion (optional)")
    p.add_argument("--motion", default=None,
                   help="a BVH motion (optional): of the source's skeleton, or of another one (a mocap clip), "
                        "then played by bone directions, its joints paired by name, else by body part (from "
                        "known names or the rig's shape); a clip standing along another axis (z up) is stood "
                        "up first")
    p.add_argument("--motion-names", default=None, metavar="SRC=CLIP,...",
                   help="source joints and the motion's joints that play them, where neither names nor body "
                        "parts pair them")


def add_batch_parser(subparsers):
    """Add the ``batch`` subcommand to an argparse `subparsers` object (``set_defaults(func=cmd_batch)``).

    Returns
    -------
    argparse.ArgumentParser
        The ``batch`` parser.
    """
    p = subparsers.add_parser(
        "batch", help="transfer one source onto many targets, one Dask task per target",
        description="Transfer one source character onto every target mesh, each in a Dask worker; a failing "
                    "target is reported and the others finish. Writes OUT/<target>/ per target and "
                    "OUT/summary.csv, OUT/summary.md. Exit status 0: all succeeded, 1: some targets failed, "
                    "2: nothing ran (bad arguments or inputs).")
    add_source_arguments(p, required=False)
    p.add_argument("--targets", nargs="+", default=None, help="a folder of .obj/.dae meshes, or mesh files")
    lm = p.add_mutually_exclusive_group()
    lm.add_argument("--auto-landmarks", action="store_true", help="find landmarks automatically")
    lm.add_argument("--landmarks-dir", default=None, help="a folder holding <target stem>.json for each target")
    p.add_argument("--makehuman-variants", type=int, default=None, metavar="N",
                   help="instead of --source/--targets: MakeHuman's default character walking onto N MakeHuman "
                        "body variants (presets, then a grid), written as OBJ into OUT/targets/ first; "
                        "auto landmarks")
    p.add_argument("--variant-fraction", type=float, default=0.4,
                   help="with --makehuman-variants: decimate the variants to this fraction of their faces "
                        "(default 0.4; 1 keeps the source's topology)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default 2; 0: sequential, "
                                                          "in this process)")
    p.add_argument("--overwrite", action="store_true", help="replace existing target folders and summary")
    p.add_argument("--no-cache", action="store_true", help="recompute every stage")
    p.add_argument("--skin-method", default=None, choices=["thesis", "inpainting", "closest"])
    p.add_argument("--orientation", default=None, choices=["fit", "none"])
    p.add_argument("--retarget", default=None, choices=["rest", "pose"],
                   help="rest (default): limbs move from their own rest pose; pose: bones point where the "
                        "source's do")
    p.add_argument("--max-influences", type=int, default=None)
    p.add_argument("--refine-passes", type=int, default=None,
                   help="refits with landmarks re-estimated from the last fit (default: 1 with "
                        "--auto-landmarks, 0 with --landmarks-dir)")
    p.add_argument("--fast", action="store_true",
                   help="the fast preset (workbench.pipeline.fast_params): no landmark-shaped rest frames, and "
                        "the refit of automatic landmarks only where the target's pose differs; a little less "
                        "accurate")
    p.add_argument("--max-target-vertices", type=int, default=None,
                   help="a denser target (a scan) is fitted through a copy decimated to about this many "
                        "vertices, and the result ends on the target as given (default 100000; 0: never)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_batch)
    return p


def _print_summary(df, wall: float, out) -> None:
    cols = ["target", "ok", "vertices", "seconds", "seconds_fitting", "worker"]
    t = df[cols].copy()
    print(t.to_string(index=False, float_format=lambda v: f"{v:.2f}", na_rep="-"))
    bad = df[~df.ok]
    print(f"{int(df.ok.sum())} of {len(df)} targets transferred in {wall:.1f} s (wall); "
          f"summary in {out}/summary.csv and summary.md")
    if len(bad):
        print(f"{len(bad)} failed:")
        for r in bad.itertuples():
            print(f"  {r.target}: {r.error}")


def run_batch_args(args) -> tuple:
    """Do what ``workbench batch`` does with parsed arguments, without printing the summary.

    Returns
    -------
    (pandas.DataFrame, float)
        The summary of :func:`batch_transfer` and the wall time of the batch
        itself in seconds (cluster start-up included; loading the source and
        writing MakeHuman variants excluded).

    Raises
    ------
    WorkbenchError
        On bad arguments or inputs, before any target runs.
    """
    from pathlib import Path

    out = Path(args.out)
    from .pipeline import fast_params

    params = {**(fast_params() if args.fast else {}),
              **{k: v for k, v in (("method", args.skin_method), ("mode", args.orientation),
                                   ("retarget", args.retarget), ("max_influences", args.max_influences),
                                   ("refine_passes", args.refine_passes)) if v is not None}}
    if args.refine_passes is not None:             # a given count of refits holds on every target
        params.pop("refine_where", None)
    if args.max_target_vertices is not None:
        params["max_target_vertices"] = None if args.max_target_vertices == 0 else args.max_target_vertices
    cache = not args.no_cache
    if args.makehuman_variants is not None:
        given = [o for o, v in (("--source", args.source), ("--skeleton", args.skeleton),
                                ("--motion", args.motion), ("--motion-names", args.motion_names),
                                ("--targets", args.targets),
                                ("--landmarks-dir", args.landmarks_dir)) if v]
        if given:
            raise WorkbenchError(f"batch: --makehuman-variants replaces {', '.join(given)}")
        names = list(makehuman_shapes(args.makehuman_variants))
        if not args.overwrite:
            busy = [n for n in ["targets", *names, *_SUMMARY_FILES]
                    if (out / n).exists() and (not (out / n).is_dir() or any((out / n).iterdir()))]
            if busy:
                raise WorkbenchError(f"batch: {busy[:4]}{' ...' if len(busy) > 4 else ''} already exist in "
                                     "the output folder (pass --overwrite to replace them)", path=out)
        from .assets import makehuman as mh
        mh.asset_dir(fetch=True)
        source = makehuman_source("walk")
        t0 = time.perf_counter()
        targets = makehuman_variants(args.makehuman_variants, out / "targets", fraction=args.variant_fraction,
                                     overwrite=args.overwrite)
        print(f"source {source.name}: {source.mesh.n_vertices} vertices, {source.skeleton.n_joints} joints, "
              f"walk of {source.motion.n_frames} frames; {len(targets)} targets written to {out / 'targets'} "
              f"in {time.perf_counter() - t0:.1f} s")
        landmarks = "auto"
    else:
        if not args.source or not args.targets:
            raise WorkbenchError("batch: give --source and --targets (or --makehuman-variants N)")
        if not args.auto_landmarks and not args.landmarks_dir:
            raise WorkbenchError("batch: give --auto-landmarks or --landmarks-dir DIR")
        from .stages.retarget import parse_names_map
        source = SourceSpec(args.source, skeleton=args.skeleton, motion=args.motion,
                            motion_names=parse_names_map(args.motion_names))
        targets = args.targets[0] if len(args.targets) == 1 and Path(args.targets[0]).is_dir() else args.targets
        landmarks = "auto" if args.auto_landmarks else args.landmarks_dir
    t0 = time.perf_counter()
    df = batch_transfer(source, targets, out, landmarks=landmarks, scheduler=args.scheduler,
                        n_workers=args.workers, params=params, cache=cache, overwrite=args.overwrite,
                        progress=not args.no_progress)
    return df, time.perf_counter() - t0


def cmd_batch(args) -> int:
    """Run ``workbench batch`` from parsed arguments (see :func:`add_batch_parser`).

    Prints the summary table and the failures.

    Returns
    -------
    int
        0 if every target succeeded, 1 if some failed (they are printed), 2 on
        a WorkbenchError before anything ran (printed to stderr).
    """
    import sys

    try:
        df, wall = run_batch_args(args)
    except WorkbenchError as exc:
        print(f"workbench batch: error: {exc}", file=sys.stderr)
        return 2
    _print_summary(df, wall, args.out)
    return 0 if df.ok.all() else 1


# ================================================================ measurement
class _LoadSampler:
    """Samples the 1-minute load average every `interval` seconds in a thread (``with`` block)."""

    def __init__(self, interval: float = 2.0):
        import threading
        self.interval, self.samples, self._stop = interval, [], threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            self.samples.append(os.getloadavg()[0])
            self._stop.wait(self.interval)

    def __enter__(self):
        self.before = os.getloadavg()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.after = os.getloadavg()
        return False


def measure_batch(n: int = 8, work="reports/batch-runs", reports="reports", *, workers: int = 2,
                  fraction: float = 0.4, notes: Sequence[str] = ()) -> tuple:
    """Run ``workbench batch --makehuman-variants n`` on `workers` local workers and sequentially; compare.

    Both runs go through the command's own path (:func:`run_batch_args`)
    with ``--no-cache`` (so the second run does not read the first one's
    stages), into ``work/distributed`` and ``work/sequential``. Writes
    ``reports/batch.csv`` (one row per target: both runs' seconds and the
    largest differences of the outputs read back) and ``reports/batch.md``
    (wall times, speed-up, load averages during each run, the check), with
    `notes` (markdown paragraphs) at the end.

    Returns
    -------
    (pandas.DataFrame, dict)
        The per-target table and the run figures.
    """
    import argparse
    import platform
    from pathlib import Path

    import pandas as pd

    from ._files import atomic_write
    from .experiments.tables import markdown_table

    work, reports = Path(work), Path(reports)
    parser = argparse.ArgumentParser(prog="workbench")
    add_batch_parser(parser.add_subparsers(dest="command", required=True))
    runs, frames = {}, {}
    for label, w in (("distributed", workers), ("sequential", 0)):
        args = parser.parse_args(["batch", "--makehuman-variants", str(n), "--variant-fraction", str(fraction),
                                  "--out", str(work / label), "--workers", str(w), "--no-cache", "--no-progress",
                                  "--overwrite"])
        with _LoadSampler() as load:
            t0 = time.perf_counter()
            df, wall = run_batch_args(args)
            total = time.perf_counter() - t0
        _print_summary(df, wall, args.out)
        frames[label] = df
        runs[label] = {"workers": w, "wall_command": total, "wall_batch": wall,
                       "sum_task_seconds": float(df.seconds.sum()), "sum_cpu_seconds": float(df.cpu_seconds.sum()),
                       "ok": int(df.ok.sum()), "targets": len(df), "load_before": load.before[0],
                       "load_during_mean": float(np.mean(load.samples)) if load.samples else float("nan"),
                       "load_during_max": float(np.max(load.samples)) if load.samples else float("nan"),
                       "load_after": load.after[0], "peak_mb_max": float(df.peak_mb.max())}
    cmp = compare_outputs(work / "distributed", work / "sequential")
    same_targets = all(_comparable_bytes(p) == _comparable_bytes(work / "sequential" / "targets" / p.name)
                       for p in sorted((work / "distributed" / "targets").glob("*.obj")))
    d, s = frames["distributed"].set_index("target"), frames["sequential"].set_index("target")
    table = pd.DataFrame({
        "target": d.index, "vertices": d.vertices.to_numpy(), "ok_dist": d.ok.to_numpy(),
        "ok_seq": s.ok.reindex(d.index).to_numpy(),
        "seconds_dist": d.seconds.to_numpy(), "fitting_dist": d.seconds_fitting.to_numpy(),
        "cpu_dist": d.cpu_seconds.to_numpy(), "worker_dist": d.worker.to_numpy(),
        "seconds_seq": s.seconds.reindex(d.index).to_numpy(), "fitting_seq": s.seconds_fitting.reindex(d.index).to_numpy(),
        "cpu_seq": s.cpu_seconds.reindex(d.index).to_numpy(),
    }).merge(cmp, on="target", how="left")
    maxcols = [c for c in table.columns if c.startswith("max_")]
    worst = float(np.nanmax(table[maxcols].to_numpy())) if len(cmp) else float("nan")
    rd, rs = runs["distributed"], runs["sequential"]
    info = {"n": n, "fraction": fraction, "cpus": os.cpu_count(), "machine": f"{platform.machine()}, "
            f"{os.cpu_count()} CPUs, Python {platform.python_version()}", "runs": runs,
            "speedup_batch": rs["wall_batch"] / rd["wall_batch"], "speedup_command": rs["wall_command"] / rd["wall_command"],
            "max_difference": worst, "files_identical": bool(len(cmp) and cmp.files_identical.all()),
            "compared": len(cmp), "targets_identical": same_targets}
    reports.mkdir(parents=True, exist_ok=True)
    with atomic_write(reports / "batch.csv", newline="") as fh:
        table.to_csv(fh, index=False)
    runs_df = pd.DataFrame([{"run": k, **v} for k, v in runs.items()])
    lines = [
        f"# Batch transfer: {workers} Dask workers against one process",
        "",
        f"`workbench batch --makehuman-variants {n} --workers {workers} --no-cache` against the same command with "
        f"`--workers 0` (in process, one target after the other). Source: MakeHuman's default character "
        f"(`Shape()`, `default` rig, 13380 vertices) with the generated walk; targets: the {min(n, 5)} presets"
        f"{f' and the first {n - 5} shapes of the grid' if n > 5 else ''}, decimated to {fraction:g} of their "
        "faces (qslim), written as OBJ and read back by the workers; automatic landmarks; no stage cache. "
        f"Machine: {info['machine']}. Written by `workbench.batch.measure_batch` "
        f"(`python -c \"from workbench.batch import measure_batch; measure_batch({n})\"`).",
        "",
        "## Runs",
        "",
        markdown_table(runs_df),
        "",
        f"Speed-up of the batch (cluster start-up included): **{info['speedup_batch']:.2f}x**; of the whole "
        f"command (source load and target writing, the same serial work in both, included): "
        f"{info['speedup_command']:.2f}x. `sum_task_seconds` adds the targets' seconds as measured in the "
        "worker, `sum_cpu_seconds` the CPU time of those tasks; `load_*` are 1-minute load averages "
        f"(`os.getloadavg()`) sampled every 2 s. On {os.cpu_count()} CPUs the ideal is "
        f"{min(workers, os.cpu_count() or 1)}x, reached only when nothing else runs.",
        "",
        "## Targets",
        "",
        markdown_table(table, ["target", "vertices", "ok_dist", "ok_seq", "seconds_dist", "fitting_dist", "cpu_dist",
                               "worker_dist", "seconds_seq", "fitting_seq", "cpu_seq"]),
        "",
        "## Check: distributed = sequential",
        "",
        f"{info['compared']} targets compared: the outputs read back (`batch.output_arrays`: target vertices, "
        "weights `(m, J)`, rest joints `(J, 3)`, joints over the walk `(frames, J, 3)`, local rotations "
        "`(frames, J, 3, 3)` and translations, new source `(n, 3)`) differ by at most "
        f"**{worst:.3g}**; every output file but `report.json` (seconds) is "
        f"{'byte-identical' if info['files_identical'] else 'NOT byte-identical'} (Collada header dates aside); "
        f"the target OBJs the two runs wrote are {'identical' if same_targets else 'NOT identical'}.",
        "",
        markdown_table(cmp, digits=3) if len(cmp) else "(nothing to compare)",
    ]
    if notes:
        lines += ["", "## Notes", ""] + [x for n_ in notes for x in (n_, "")]
    with atomic_write(reports / "batch.md") as fh:
        fh.write("\n".join(lines).rstrip() + "\n")
    return table, info
