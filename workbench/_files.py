"""Atomic output: write to a temporary file beside the target, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write", "atomic_directory"]

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", *, encoding: str | None = "utf-8",
                 newline: str | None = None):
    """Open a temporary file next to `path`; on success rename it onto `path`.

    If the block raises (or the process is interrupted), `path` is left as it
    was and the temporary file is removed, so no half-written output remains.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_write(d / "a.txt") as fh:
    ...     _ = fh.write("hello")
    >>> (d / "a.txt").read_text()
    'hello'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_UMASK)           # mkstemp makes 0600; outputs get an ordinary file's mode
    binary = "b" in mode
    try:
        with os.fdopen(fd, mode, **({} if binary else {"encoding": encoding, "newline": newline})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _new_directory(parent: Path, prefix: str, suffix: str) -> Path:
    """A new, uniquely named folder in `parent` with the ordinary mode (``0o777 & ~umask``; mkdtemp's is 0o700)."""
    import secrets

    for _ in range(100):
        p = parent / f"{prefix}{secrets.token_hex(6)}{suffix}"
        try:
            p.mkdir()
        except FileExistsError:
            continue
        return p
    raise FileExistsError(f"no free temporary name in {parent}")


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, overwrite: bool = False, inputs=()):
    """Build a directory in a temporary sibling; on success move it to `path` in one rename.

    Yields the temporary folder to write into. If the block raises, nothing is
    left behind and an existing `path` is untouched. An existing non-empty
    `path` is replaced only with ``overwrite=True``, and never when one of
    `inputs` (paths read by the run) lies inside it.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()) / "out"
    >>> with atomic_directory(d) as tmp:
    ...     _ = (tmp / "a.txt").write_text("hi")
    >>> sorted(p.name for p in d.iterdir())
    ['a.txt']
    """
    import shutil

    from .errors import WorkbenchError

    path = Path(path).absolute()
    for inp in inputs:
        try:
            Path(inp).resolve().relative_to(path.resolve())
        except ValueError:
            continue
        raise WorkbenchError(f"output directory {path} holds an input ({inp}); choose another --out",
                             path=path)
    if path.exists() and not path.is_dir():
        raise WorkbenchError("output path exists and is not a directory", path=path)
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise WorkbenchError("output directory is not empty (pass overwrite=True / --overwrite to replace it)",
                             path=path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_directory(path.parent, f".{path.name}.", ".partial")
    try:
        yield tmp
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.rmdir(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
