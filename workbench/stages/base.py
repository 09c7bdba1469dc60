"""What every stage shares: frozen parameters, a result, and an on-disk cache.

A stage is a small class with a frozen ``Params`` dataclass, a ``version``
and a ``compute(params, *inputs)`` static method returning a result
dataclass. ``Stage.run(*inputs)`` goes through ``joblib.Memory``: the key is
a hash of the stage's name and version, its parameters and its inputs
(arrays hashed by content), so re-running a notebook cell with the same
inputs returns at once, and changing one parameter re-runs that stage (and,
through their changed inputs, the stages after it), nothing before it.

The cache lives in ``$WORKBENCH_CACHE`` if set, else ``<checkout>/.workbench-cache``
in a source checkout, else ``~/.cache/workbench/stages``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any, ClassVar

import joblib

__all__ = ["Stage", "cache_dir", "memory", "clear_cache"]

ENV_CACHE = "WORKBENCH_CACHE"
_memories: dict = {}


def cache_dir() -> Path:
    """The folder of the stage cache (see the module docstring)."""
    env = os.environ.get(ENV_CACHE)
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "pyproject.toml").is_file():
        return checkout / ".workbench-cache"
    return Path.home() / ".cache" / "workbench" / "stages"


def memory(location: str | os.PathLike | None = None) -> joblib.Memory:
    """The shared ``joblib.Memory`` for `location` (default :func:`cache_dir`)."""
    loc = str(Path(location) if location is not None else cache_dir())
    if loc not in _memories:
        _memories[loc] = joblib.Memory(loc, verbose=0)
    return _memories[loc]


def clear_cache(location: str | os.PathLike | None = None) -> None:
    """Remove every cached stage result."""
    memory(location).clear(warn=False)


def _compute(stage_name: str, version: int, cls: type, params: Any, inputs: tuple) -> Any:
    """The cached call; `stage_name` and `version` are part of the key."""
    t0 = time.perf_counter()
    result = cls.compute(params, *inputs)
    if dataclasses.is_dataclass(result) and hasattr(result, "seconds"):
        result = dataclasses.replace(result, seconds=time.perf_counter() - t0)
    return result




class Stage:
    """Base class: subclasses set ``name``, ``version``, ``Params`` and ``compute``."""

    name: ClassVar[str] = "stage"
    version: ClassVar[int] = 1
    Params: ClassVar[type]

    def __init__(self, params: Any = None, *, cache: bool | str | os.PathLike = True, **overrides):
        if params is None:
            params = self.Params(**overrides)
        elif overrides:
            params = dataclasses.replace(params, **overrides)
        self.params = params
        self.cache = cache

    @staticmethod
    def compute(params, *inputs):  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, *inputs):
        """The stage's result for `inputs`, from the cache when it has been computed before."""
        if self.cache is False:
            return _compute(self.name, self.version, type(self), self.params, inputs)
        location = None if self.cache is True else self.cache
        fn = memory(location).cache(_compute)
        return fn(self.name, self.version, type(self), self.params, inputs)

    def is_cached(self, *inputs) -> bool:
        """Whether :meth:`run` would return a stored result for `inputs`."""
        if self.cache is False:
            return False
        location = None if self.cache is True else self.cache
        fn = memory(location).cache(_compute)
        return fn.check_call_in_cache(self.name, self.version, type(self), self.params, inputs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"
