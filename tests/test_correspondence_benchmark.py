"""The correspondence benchmark's command writes its tables, plot and run facts (one small run)."""

import numpy as np
import pandas as pd
import pytest

from workbench import WorkbenchError
from workbench.experiments import correspondence as bench

pytestmark = pytest.mark.assets


def test_one_pair_writes_the_tables_the_plot_and_the_run_facts(tmp_path):
    df = bench.run_benchmark(out=tmp_path, methods=("workbench", "workbench_fast", "closest"),
                             landmark_modes=("truth",), shapes=("child",), remeshes=("decimate",), poses=(),
                             progress=False, repeats=2)
    csv = pd.read_csv(tmp_path / "correspondence.csv")
    assert list(csv.method) == ["workbench", "workbench_fast", "closest"] and list(df.method) == list(csv.method)
    assert (csv.seconds > 0).all() and (csv.peak_MiB >= 0).all()
    assert set(csv.memory_method) <= {"VmHWM", "ru_maxrss"} and (csv.repeats == 2).all()
    assert (csv.seconds_min <= csv.seconds).all() and (csv.seconds <= csv.seconds_max).all()
    ours, closest = csv.set_index("method").loc["workbench"], csv.set_index("method").loc["closest"]
    # the paired ratio: 1 for ours, and within what the spreads of the two allow for the other
    assert ours.x_ours == 1.0
    assert closest.seconds_min / ours.seconds_max <= closest.x_ours <= closest.seconds_max / ours.seconds_min
    # the fast preset: no landmark-shaped frames, its own paired column, and still far better than closest point
    fast = csv.set_index("method").loc["workbench_fast"]
    assert fast.x_fast == 1.0 and ours.x_fast == pytest.approx(1 / fast.x_ours, rel=0.5)
    assert ours["s_reference"] > 0 and np.isnan(fast["s_reference"])
    assert fast["mean_%"] < 0.3 < closest["mean_%"]
    # the fit beats closest point by far on the child (0.11 against 1.04 % mean on the full benchmark)
    assert ours["mean_%"] < 0.3 < closest["mean_%"] and ours["p95_%"] < closest["p95_%"]
    assert ours["s_fitting"] > 0 and ours.n_landmarks == 60 and ours["lr_swap_%"] == 0
    text = (tmp_path / "correspondence.md").read_text()
    assert "Started " in text and "Load average" in text and "median of 2 runs" in text and "`x_ours`" in text
    from workbench.experiments.timing import machine_facts
    assert f"Machine: cpu {machine_facts()['cpu']}, cores " in text     # seconds from another CPU are not comparable
    assert "`workbench experiments correspondence --repeats 2`" in text
    assert "| child/decimate-0.4 | truth | workbench |" in text
    assert "## Against the issue's targets" in text and "## The fast preset against the targets" in text
    assert "- truth landmarks: mean <= half the best peer's on 1 of 1" in text
    assert (tmp_path / "correspondence_cumulative.png").stat().st_size > 0
    assert not (tmp_path / "correspondence_posed.csv").exists()
    # every method's errors per body part of the source; the parts' sums add up to the mean
    parts = pd.read_csv(tmp_path / "correspondence_parts.csv")
    assert set(parts.method) == {"workbench", "workbench_fast", "closest"} and parts.part.nunique() == 14
    for method, g in parts.groupby("method"):
        assert g.vertices.sum() == 13380
        assert g["sum_%"].sum() / 13380 == pytest.approx(csv.set_index("method").loc[method, "mean_%"])
    assert "## Where the error lies" not in text               # it needs both kinds of landmarks


def test_the_where_table_splits_the_automatic_landmarks_excess_by_region():
    rows = []
    for mode, legs in (("truth", 0.1), ("auto", 0.4)):       # only the legs differ: 0.3 more on 100 vertices
        for part, mean in (("head", 0.05), ("trunk", 0.1), ("L upper arm", 0.1), ("L hand", 0.1),
                           ("L thigh", legs), ("R shin", legs), ("L foot", 0.1)):
            rows.append({"pair": "p", "landmarks": mode, "method": "workbench", "part": part, "vertices": 50,
                         "mean_%": mean, "p95_%": mean, "sum_%": 50 * mean})
    text = bench._where_table(pd.DataFrame(rows))
    head, _, row = text.strip().splitlines()
    cells = dict(zip([c.strip() for c in head.strip("|").split("|")], [c.strip() for c in row.strip("|").split("|")]))
    assert cells["legs truth / auto"] == "0.100 / 0.400" and cells["legs share"] == "100 %"
    assert cells["arms share"] == "0 %" and cells["head truth / auto"] == "0.050 / 0.050"
    assert bench._where_table(pd.DataFrame(rows[:7])) == ""  # truth only: nothing to split


def test_an_unknown_pose_or_a_bad_repeat_count_is_refused_before_any_work(tmp_path):
    with pytest.raises(WorkbenchError, match="poses must be among"):
        bench.run_benchmark(out=tmp_path, poses=("handstand",), progress=False)
    for bad in (0, 1.5, True):
        with pytest.raises(WorkbenchError, match="repeats must be a positive integer"):
            bench.run_benchmark(out=tmp_path, repeats=bad, progress=False)
    assert not any(tmp_path.iterdir())


def test_level_departure_is_zero_for_a_moved_copy_and_positive_where_the_truth_sinks_the_thigh():
    from scipy.spatial.transform import Rotation

    from workbench.assets import makehuman as mh
    from workbench.experiments.characters import PARTS
    from workbench.experiments.datasets import CorrespondencePair

    source = mh.load_body_mesh(mh.Shape())
    labels = bench.source_parts(source)
    R = Rotation.from_euler("yxz", [40, 8, -5], degrees=True).as_matrix()
    moved = 1.2 * source.V @ R.T + [1.0, -2.0, 0.5]
    height = 1.2 * float(np.ptp(source.V[:, 1]))
    copy = CorrespondencePair("copy", source, source.with_vertices(moved), moved, height)
    assert abs(bench.level_departure(copy, labels)).max() < 1e-9
    # sink the thighs' vertices by up to 1 % of the height, most at the middle of their height range
    thigh = np.isin(labels, [PARTS.index("L thigh"), PARTS.index("R thigh")])
    y = source.V[:, 1]
    lo, hi = y[thigh].min(), y[thigh].max()
    sink = np.where(thigh, np.sin(np.pi * (y - lo) / (hi - lo)), 0.0) * 0.01 * float(np.ptp(source.V[:, 1]))
    V = source.V - sink[:, None] * [0.0, 1.0, 0.0]
    sunk = CorrespondencePair("sunk", source, source.with_vertices(V), V, float(np.ptp(source.V[:, 1])))
    dep = bench.level_departure(sunk, labels)
    assert dep.shape == (10,) and dep[1:4].min() > 0.2 and dep.max() <= 1.0 + 1e-9 and abs(dep[-1]) < 0.05
    with pytest.raises(WorkbenchError, match="no leg vertices"):
        bench.level_departure(copy, np.zeros(source.n_vertices, dtype=np.int64))


def _rows(ours_auto_mean=0.2, ours_seconds=3.0):
    """A synthetic benchmark table: one pair, both kinds of landmarks, ours and three peers."""
    rows = []
    for mode in ("truth", "auto"):
        for method, seconds, x, mean, p95 in (
                ("workbench", ours_seconds, 1.0, 0.1 if mode == "truth" else ours_auto_mean, 0.3),
                ("closest", 0.05, 0.02, 1.0, 0.5),                      # the lowest p95 of the peers
                ("nricp_amberg", 24.0, 8.0, 0.5, 1.2),
                ("nricp_sumner", 12.0, 4.0, 0.25, 0.7)):
            rows.append({"pair": "p", "landmarks": mode, "method": method, "target_vertices": 5353,
                         "seconds": seconds, "x_ours": x, "mean_%": mean, "p95_%": p95})
    return pd.DataFrame(rows)


def test_the_target_check_takes_the_best_peer_per_column_and_the_faster_nricp_peer():
    check = bench.target_check(_rows()).set_index("landmarks")
    truth, auto = check.loc["truth"], check.loc["auto"]
    assert truth["peer_mean_%"] == 0.25 and truth.mean_ratio == pytest.approx(0.4)
    assert truth["peer_p95_%"] == 0.5 and truth.p95_ratio == pytest.approx(0.6)   # closest's p95, not sumner's
    assert truth.x_nricp == 4.0                                # sumner, not the closest-point baseline
    assert np.isnan(truth.auto_over_truth) and auto.auto_over_truth == pytest.approx(2.0)
    text = bench._targets_text(bench.target_check(_rows()))
    assert "- truth landmarks: mean <= half the best peer's on 1 of 1, p95 on 0 of 1;" in text
    assert "automatic within 1.5x of true landmarks on 0 of 1." in text
    assert "automatic within 1.5x of true landmarks on 1 of 1." in bench._targets_text(
        bench.target_check(_rows(ours_auto_mean=0.15)))
    slow = bench._targets_text(bench.target_check(_rows(ours_seconds=11.0)))
    assert "<= 10 s on 0 of 1" in slow


def test_the_target_check_judges_the_fast_preset_by_its_own_paired_speed_ups():
    rows = _rows()
    fast = rows[rows.method == "workbench"].assign(method="workbench_fast", seconds=2.0, x_ours=2 / 3)
    fast["mean_%"] = [0.11, 0.22]
    table = pd.concat([rows, fast], ignore_index=True)
    table["x_fast"] = table.seconds / 2.0                    # sumner 6x, amberg 12x over the fast preset
    check = bench.target_check(table, ours="workbench_fast").set_index("landmarks")
    assert check.loc["truth", "x_nricp"] == 6.0 and check.loc["truth", "seconds"] == 2.0
    assert check.loc["truth", "mean_ratio"] == pytest.approx(0.44)
    assert check.loc["auto", "auto_over_truth"] == pytest.approx(2.0)    # its own auto over its own truth
    assert bench.target_check(table).set_index("landmarks").loc["truth", "x_nricp"] == 4.0
    with pytest.raises(WorkbenchError, match="lacks the columns"):
        bench.target_check(rows, ours="workbench_fast")
    with pytest.raises(WorkbenchError, match="ours must be one of"):
        bench.target_check(table, ours="closest")


def test_the_target_check_refuses_a_table_without_its_columns():
    with pytest.raises(WorkbenchError, match="lacks the columns"):
        bench.target_check(_rows().drop(columns=["x_ours"]))
    assert bench.target_check(_rows()[lambda d: d.method == "workbench"]).empty   # no peers: nothing to judge
