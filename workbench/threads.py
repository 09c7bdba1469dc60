"""How many threads the workbench's own parallel parts use, in this process or in a batch worker.

Two parts of a fit run on several threads: libigl's closest points (its own thread
pool, sized once per process from ``IGL_NUM_THREADS``) and the backward pairs'
nearest-vertex query (scipy's ``cKDTree.query(workers=...)``, sized here by
:func:`num_threads`). In one process both use the machine's cores. Batch workers
share the cores: two workers on two cores, each with two threads, cost a target
9.4 s in a worker against 7.3 s in one process, and a batch of 8 MakeHuman variants
took 41.5-44.1 s where single-threaded workers took 36.9-37.7 s (same outputs, byte
for byte). :func:`worker_env` gives each local worker its share.
"""

from __future__ import annotations

import os

from .errors import WorkbenchError

__all__ = ["ENV", "usable_cores", "num_threads", "worker_env"]

ENV = "WORKBENCH_NUM_THREADS"
"""Environment variable: threads of the workbench's own parallel queries (a positive integer)."""

_IGL_ENV = "IGL_NUM_THREADS"
_DEFAULT_CAP = 2        # measured on 2 cores: two threads halve the query (12.8 -> 7.6 ms at 12272 points)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it).

    Examples
    --------
    >>> usable_cores() >= 1
    True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):                  # not every platform has affinity
        return max(1, os.cpu_count() or 1)


def num_threads() -> int:
    """Threads for the workbench's own parallel queries: ``$WORKBENCH_NUM_THREADS``, else up to 2 cores.

    Read at each call, so a worker's environment (:func:`worker_env`) takes effect.

    Returns
    -------
    int
        At least 1.

    Raises
    ------
    WorkbenchError
        If ``WORKBENCH_NUM_THREADS`` is set to anything but a positive integer.

    Examples
    --------
    >>> num_threads() >= 1
    True
    """
    value = os.environ.get(ENV)
    if value is None or value.strip() == "":
        return min(_DEFAULT_CAP, usable_cores())
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise WorkbenchError(f"${ENV}: expected a positive integer, got {value!r}")
    return n


def worker_env(n_workers: int, *, cores: int | None = None) -> dict:
    """Environment for each of `n_workers` local worker processes: an equal share of the cores.

    Sets ``IGL_NUM_THREADS`` (libigl's pool) and ``WORKBENCH_NUM_THREADS`` to
    ``max(1, cores // n_workers)``; a variable already set in this process's
    environment is left to the user (Dask passes it on).

    Parameters
    ----------
    n_workers : int
        Worker processes sharing the machine (>= 1).
    cores : int, keyword-only, optional
        The cores to share (default :func:`usable_cores`).

    Returns
    -------
    dict of str to str
        Variables to set in every worker (Dask's ``Nanny(env=...)``).

    Examples
    --------
    >>> env = worker_env(2, cores=2)
    >>> [env.get(k) for k in ("IGL_NUM_THREADS", "WORKBENCH_NUM_THREADS")] == [
    ...     None if k in os.environ else "1" for k in ("IGL_NUM_THREADS", "WORKBENCH_NUM_THREADS")]
    True
    """
    n_workers = int(n_workers)
    if n_workers < 1:
        raise WorkbenchError(f"worker_env: n_workers must be >= 1, got {n_workers}")
    share = str(max(1, (usable_cores() if cores is None else int(cores)) // n_workers))
    return {k: share for k in (_IGL_ENV, ENV) if k not in os.environ}
