"""PeakMemory: the peak resident growth of a block, read from the kernel, at no cost inside it."""

import time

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


def test_the_probe_does_not_slow_python_allocations_down():
    def work():
        t = time.perf_counter()
        [{"k": [i]} for i in range(200_000)]
        return time.perf_counter() - t
    bare = min(work() for _ in range(3))
    with PeakMemory():
        probed = min(work() for _ in range(3))
    # tracemalloc makes this loop several times slower; the kernel's counter costs nothing in the block
    assert probed < 1.5 * bare + 0.02
