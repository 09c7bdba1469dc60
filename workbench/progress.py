"""Progress of long stages: a progress bar, and listeners that see every outer iteration's energy.

The iterative stages (fairing, fitting) call :func:`report` after each outer
iteration with the stage's name, the iteration, an upper bound on their
count and the energy. :func:`listen` subscribes a function for the length of
a ``with`` block (``workbench.viz.energy_monitor`` draws the history live in
a notebook); :func:`bar` is the progress bar those stages show: ``tqdm.auto``
(a widget) in a notebook, plain ``tqdm`` in a terminal, nothing when the
output is not interactive (CI logs, Dask workers) or ``WORKBENCH_PROGRESS=0``.

Progress is outside the stage cache: a cached result returns without
reporting anything.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from typing import Callable

__all__ = ["listen", "report", "bar", "in_kernel"]

_listeners: list = []
_lock = threading.Lock()


@contextlib.contextmanager
def listen(fn: Callable[[str, int, int, float], None]):
    """Call ``fn(stage, iteration, total, energy)`` after every outer iteration inside the block.

    Examples
    --------
    >>> seen = []
    >>> with listen(lambda *a: seen.append(a)):
    ...     report("fitting", 0, 10, 1.5)
    >>> seen
    [('fitting', 0, 10, 1.5)]
    """
    with _lock:
        _listeners.append(fn)
    try:
        yield fn
    finally:
        with _lock:
            _listeners.remove(fn)


def report(stage: str, iteration: int, total: int, energy: float) -> None:
    """Tell the listeners about one outer iteration (a listener's exception is not the stage's failure)."""
    for fn in list(_listeners):
        try:
            fn(stage, int(iteration), int(total), float(energy))
        except Exception:                          # a broken display must not stop a solve
            pass


def in_kernel() -> bool:
    """Whether this runs in a Jupyter kernel (JupyterLab, Notebook, VS Code...), not a plain interpreter."""
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def bar(desc: str, total: int):
    """A progress bar over `total` outer iterations (disabled when nobody would see it)."""
    off = os.environ.get("WORKBENCH_PROGRESS", "").strip().lower() in ("0", "false", "no", "off")
    if in_kernel():
        from tqdm.auto import tqdm
        return tqdm(total=total, desc=desc, disable=off, leave=False)
    from tqdm import tqdm
    interactive = hasattr(sys.stderr, "isatty") and sys.stderr.isatty()
    return tqdm(total=total, desc=desc, disable=off or not interactive, leave=False)
