"""PeakMemory: the peak resident growth of a block, read from the kernel, at no cost inside it."""

import time
import tracemalloc

import numpy as np

from workbench.experiments.memory import PeakMemory


def test_a_block_that_touches_memory_shows_it_and_an_idle_one_does_not():
    with PeakMemory() as big:
        a = np.ones(2**25)                       # 256 MiB, every page written
        a[::512] += 1.0
    del a
    with PeakMemory() as idle:
        time.sleep(0.01)
    assert big.method == idle.method and big.method in ("VmHWM", "ru_maxrss")
    assert big.peak_kib >= 0 and idle.peak_kib >= 0 and big.rss_before_kib > 0
    if big.method == "VmHWM":                    # Linux: the reset high-water mark sees the 256 MiB
        assert 240 * 1024 <= big.peak_kib <= 400 * 1024
        assert idle.peak_kib < 16 * 1024


def test_the_probe_leaves_python_allocations_untraced():
    # tracemalloc, which the correspondence benchmark used before, hooks every allocation in the
    # block (a loop of small allocations runs about 4x slower); the kernel's counter needs no hook
    assert not tracemalloc.is_tracing()
    with PeakMemory() as peak:
        assert not tracemalloc.is_tracing()
        blocks = [bytearray(4096) for _ in range(1000)]
    assert not tracemalloc.is_tracing() and len(blocks) == 1000 and peak.peak_kib >= 0


def test_the_docstring_example_runs():
    import doctest

    from workbench.experiments import memory
    result = doctest.testmod(memory)
    assert result.attempted >= 2 and result.failed == 0
