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
"""

from __future__ import annotations

import logging
import os
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from .errors import WorkbenchError

__all__ = ["Outcome", "run_tasks"]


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
        Threads per worker (1: the numerical libraries use their own threads).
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
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR, memory_limit=memory_limit)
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
