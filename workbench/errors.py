"""The one exception type for bad input, and helpers that build its message."""

from __future__ import annotations

import os

__all__ = ["WorkbenchError"]


class WorkbenchError(ValueError):
    """Bad input: a file, an array or a parameter that is not what a stage expects.

    The message names the file (if any), the place (line, element, pair
    number) and what was expected, e.g.
    ``walk.bvh: line 12: expected '{' after 'JOINT Hips', got 'OFFSET'``.

    Parameters
    ----------
    message : str
        What was expected and what was found.
    path : str or os.PathLike, optional, keyword-only
        The file the bad input came from.
    where : str, optional, keyword-only
        The place inside that file or input (``"line 12"``, ``"<skin id='x'>"``,
        ``"pair 3"``).

    Examples
    --------
    >>> str(WorkbenchError("expected 3 floats", path="a.obj", where="line 7"))
    'a.obj: line 7: expected 3 floats'
    """

    def __init__(self, message: str, *, path: str | os.PathLike | None = None,
                 where: str | None = None):
        self.message = message
        self.path = None if path is None else os.fspath(path)
        self.where = where
        parts = [p for p in (self.path, where) if p]
        super().__init__(": ".join(parts + [message]))
