"""The dense-target comparison (workbench.experiments.dense): its table, on a target subdivided once."""

import argparse

import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.experiments import dense

pytestmark = pytest.mark.assets


def test_a_subdivided_target_keeps_the_surface_and_the_comparison_writes_its_table(tmp_path):
    from workbench.geometry.closest import ClosestPointQuery

    pair, target = dense.dense_pair("child", subdivisions=1)
    assert target.n_vertices > 3.9 * pair.target.n_vertices
    off = np.sqrt(ClosestPointQuery(pair.target.V, pair.target.F).query(target.V).sqr_distance)
    assert off.max() < 1e-9 * pair.height
    df = dense.run_dense(out=tmp_path, shape="child", subdivisions=1, limits=(None, 20_000), landmark_modes=("truth",))
    assert list(df["max_target_vertices"]) == ["none", 20_000]
    whole, copy = df.iloc[0], df.iloc[1]
    assert whole["fit_vertices"] == whole["target_vertices"] == target.n_vertices
    assert 19_000 <= copy["fit_vertices"] <= 20_000 and copy["s_decimation"] > 0 == whole["s_decimation"]
    assert copy["mean_%"] < 1.2 * whole["mean_%"] and whole["mean_%"] < 0.3
    text = (tmp_path / "dense.md").read_text()
    assert "Command: `workbench experiments dense`" in text and "| truth | none |" in text
    assert (tmp_path / "dense.csv").is_file()


def test_the_command_line_and_bad_arguments():
    parser = argparse.ArgumentParser()
    dense.add_dense_parser(parser.add_subparsers(dest="experiment"))
    args = parser.parse_args(["dense", "--subdivisions", "2", "--limits", "none", "50000"])
    assert args.func is dense.cmd_dense and args.subdivisions == 2 and args.limits == ["none", "50000"]
    with pytest.raises(WorkbenchError, match="subdivisions must be an integer from 0 to 4"):
        dense.dense_pair("child", subdivisions=5)
    with pytest.raises(WorkbenchError, match="--limits takes 'none' or vertex counts"):
        dense.cmd_dense(parser.parse_args(["dense", "--limits", "lots"]))
