"""Peak resident memory of a block of code, without slowing it down.

:class:`PeakMemory` reads the resident set's high-water mark (``VmHWM`` of
``/proc/self/status``), reset on entry through ``/proc/self/clear_refs``, and
reports its growth over the resident size at entry. Unlike ``tracemalloc`` it
costs no time inside the block (tracemalloc hooks every Python allocation: it
made the correspondence pipeline about 1.3 s slower on a 4 s run) and it counts
native allocations (CHOLMOD, libigl, BLAS) that tracemalloc does not see. It
counts pages, not bytes, misses memory re-used inside the allocator's pools and
includes library pages first touched in the block. Where ``clear_refs`` cannot
be written it falls back to the growth of ``ru_maxrss`` (a lower bound: 0
unless the block exceeds the process's earlier peak); ``method`` says which.
"""

from __future__ import annotations

__all__ = ["PeakMemory", "proc_kib"]


def proc_kib(key: str, path: str = "/proc/self/status") -> int | None:
    """A ``key: value kB`` field of a ``/proc`` file (``VmHWM``, ``VmRSS``; ``MemAvailable`` of
    ``/proc/meminfo``) in KiB, None where the file or the field is missing."""
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _malloc_trim() -> None:
    """glibc's ``malloc_trim(0)``: return free heap pages to the system (no-op elsewhere)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class PeakMemory:
    """Context manager: the peak resident memory growth of its block.

    Attributes (after the block)
    ----------------------------
    peak_kib : int
        The high-water mark minus the resident size at entry, KiB (>= 0).
    rss_before_kib : int
        The resident size at entry, KiB.
    method : {"VmHWM", "ru_maxrss"}
        How the peak was read (see the module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> with PeakMemory() as peak:
    ...     a = np.ones(2**24)                   # 128 MiB, touched
    >>> peak.method != "VmHWM" or peak.peak_kib > 100 * 1024
    True
    """

    def __enter__(self) -> "PeakMemory":
        import gc
        import resource

        gc.collect()
        _malloc_trim()                         # freed heap back to the system: re-used pages would hide
        self.method = "ru_maxrss"
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            if proc_kib("VmHWM") is not None:
                self.method = "VmHWM"
        except OSError:
            pass
        self.rss0 = proc_kib("VmRSS") or 0
        self.maxrss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return self

    def __exit__(self, *exc):
        import resource

        if self.method == "VmHWM":
            self.peak_kib = max(0, (proc_kib("VmHWM") or 0) - self.rss0)
        else:
            self.peak_kib = max(0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - self.maxrss0)
        self.rss_before_kib = self.rss0
        return False
