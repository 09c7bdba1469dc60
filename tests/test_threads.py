"""workbench.threads: the thread budget of this process and of batch workers."""

import numpy as np
import pytest

from workbench.errors import WorkbenchError
from workbench.stages.fitting import symmetric_targets
from workbench.threads import ENV, num_threads, usable_cores, worker_env


def test_num_threads_reads_the_environment_at_each_call(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert num_threads() == min(2, usable_cores())
    monkeypatch.setenv(ENV, "3")
    assert num_threads() == 3
    monkeypatch.setenv(ENV, " ")
    assert num_threads() == min(2, usable_cores())


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_num_threads_rejects_what_is_not_a_positive_integer(monkeypatch, value):
    monkeypatch.setenv(ENV, value)
    with pytest.raises(WorkbenchError, match=f"WORKBENCH_NUM_THREADS: expected a positive integer, got '{value}'"):
        num_threads()


def test_worker_env_shares_the_cores_and_leaves_a_users_setting(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    monkeypatch.delenv("IGL_NUM_THREADS", raising=False)
    assert worker_env(2, cores=2) == {"IGL_NUM_THREADS": "1", ENV: "1"}
    assert worker_env(2, cores=8) == {"IGL_NUM_THREADS": "4", ENV: "4"}
    assert worker_env(3, cores=2) == {"IGL_NUM_THREADS": "1", ENV: "1"}      # never 0
    assert worker_env(1, cores=2) == {"IGL_NUM_THREADS": "2", ENV: "2"}
    monkeypatch.setenv("IGL_NUM_THREADS", "2")
    assert worker_env(2, cores=2) == {ENV: "1"}
    with pytest.raises(WorkbenchError, match="n_workers must be >= 1"):
        worker_env(0)


def test_the_backward_query_gives_the_same_pairs_on_any_number_of_threads(monkeypatch):
    # what lets batch workers run single-threaded and still write the in-process run's bytes
    rng = np.random.default_rng(0)
    X, Xt = rng.normal(size=(4000, 3)), rng.normal(size=(3000, 3))
    forward = X + 0.01 * rng.normal(size=X.shape)
    out = []
    for k in ("1", "2", "4"):
        monkeypatch.setenv(ENV, k)
        out.append(symmetric_targets(forward, X, Xt, 4.0))
    assert all(np.array_equal(out[0], o) for o in out[1:])
