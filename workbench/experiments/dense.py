"""A dense target (a scan's vertex count): fitted as it is, and through its decimated copy.

``workbench experiments dense`` writes ``reports/dense.csv`` and ``reports/dense.md``.

The target is a correspondence-benchmark pair's (by default the tall heavy man on MPFB2's `notoes`
topology, 12272 vertices, moved) subdivided by libigl's ``upsample`` (each triangle into four, the new
vertices at edge midpoints): the surface stays the same, so every source vertex's true position still
holds. Three subdivisions give 785282 vertices. For true landmarks (the benchmark's 60, their target
points carried onto the subdivided mesh) and automatic ones, :func:`workbench.correspond` runs once
with the target as it is (``max_target_vertices=None``) and once with each given limit
(:mod:`workbench.stages.decimation`), the stage cache off. Columns: seconds, the peak resident memory
growth (:class:`workbench.experiments.memory.PeakMemory`), the copy's vertices, and the new source's
error against the truth (mean, p95, max, % of the height).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Mesh

__all__ = ["dense_pair", "run_dense", "add_dense_parser", "cmd_dense"]


def dense_pair(shape: str = "tall_heavy_man", *, remesh: str = "topology", subdivisions: int = 3, seed: int = 0):
    """``(pair, dense)``: a benchmark pair and its target subdivided `subdivisions` times (the same surface)."""
    import igl

    from .datasets import correspondence_pair

    if isinstance(subdivisions, bool) or not isinstance(subdivisions, (int, np.integer)) or not 0 <= subdivisions <= 4:
        raise WorkbenchError(f"dense: subdivisions must be an integer from 0 to 4, got {subdivisions!r}")
    pair = correspondence_pair(shape, remesh=remesh, seed=seed)
    V, F = pair.target.V, pair.target.F
    for _ in range(int(subdivisions)):
        V, F = igl.upsample(V, F)
    dense = Mesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64),
                 name=f"{pair.target.name or pair.name}-x{4 ** int(subdivisions)}")
    return pair, dense


def run_dense(*, out: str | Path = "reports", shape: str = "tall_heavy_man", remesh: str = "topology",
              subdivisions: int = 3, limits=(None, 100_000), landmark_modes=("truth", "auto"),
              n_landmarks: int = 60, seed: int = 0) -> pd.DataFrame:
    """Run the comparison (see the module docstring) and write ``dense.{csv,md}`` into `out`."""
    from ..metrics import correspondence_errors
    from ..pipeline import _targets_onto, correspond
    from .correspondence import benchmark_landmarks
    from .memory import PeakMemory
    from .tables import markdown_table
    from .timing import machine_line

    for mode in landmark_modes:
        if mode not in ("truth", "auto"):
            raise WorkbenchError(f"dense: landmark modes are 'truth' and 'auto', got {mode!r}")
    pair, dense = dense_pair(shape, remesh=remesh, subdivisions=subdivisions, seed=seed)
    started, t_start, load_start = time.strftime("%Y-%m-%d %H:%M:%S"), time.perf_counter(), os.getloadavg()
    rows = []
    for mode in landmark_modes:
        if mode == "truth":
            lm, _, _ = benchmark_landmarks(pair, "truth", n_landmarks=n_landmarks, seed=seed)
            given = _targets_onto(lm, pair.target, dense)
        else:
            given = "auto"
        for limit in limits:
            with PeakMemory() as peak:
                t0 = time.perf_counter()
                res = correspond(pair.source, dense, given, cache=False, max_target_vertices=limit)
                seconds = time.perf_counter() - t0
            e = correspondence_errors(res.new_source.V, pair.truth, pair.height)
            stages = res.timings.groupby(res.timings["stage"].str.split(" ").str[0])["seconds"].sum()
            rows.append({"landmarks": mode, "max_target_vertices": "none" if limit is None else int(limit),
                         "target_vertices": dense.n_vertices,
                         "fit_vertices": dense.n_vertices if res.fit_target is None else res.fit_target.n_vertices,
                         "seconds": seconds, "s_decimation": float(stages.get("decimation", 0.0)),
                         "s_fairing": float(stages.get("fairing", 0.0)), "s_fitting": float(stages.get("fitting", 0.0)),
                         "peak_MiB": peak.peak_kib / 1024, "mean_%": e["mean"], "p95_%": e["p95"], "max_%": e["max"]})
    elapsed, load_end = time.perf_counter() - t_start, os.getloadavg()
    df = pd.DataFrame(rows)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "dense.csv") as fh:
        df.to_csv(fh, index=False)
    lines = ["# A dense target, as it is and through its decimated copy", "",
             f"Target: `{pair.name}` subdivided {subdivisions} times by libigl's `upsample` ({pair.target.n_vertices} -> "
             f"{dense.n_vertices} vertices, the same surface, so the truth holds); source: MakeHuman's body "
             f"({pair.source.n_vertices} vertices). `max_target_vertices`: `none` fits the target as it is; a number "
             "fits a copy decimated to about that many vertices (`workbench.stages.decimation`) and ends the new "
             "source on the target. True landmarks: the correspondence benchmark's 60, carried onto the subdivided "
             "mesh. One run each, the stage cache off; `peak_MiB` is the resident high-water mark's growth; errors "
             "in % of the height against the true positions.", "",
             f"Command: `workbench experiments dense`. Started {started}; took {elapsed / 60:.1f} min. Load average "
             f"(1, 5, 15 min) at the start {tuple(round(v, 2) for v in load_start)}, at the end "
             f"{tuple(round(v, 2) for v in load_end)}. Machine: {machine_line()}.", "",
             markdown_table(df).rstrip(), ""]
    with atomic_write(out / "dense.md") as fh:
        fh.write("\n".join(lines))
    return df


def add_dense_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``dense`` to the ``workbench experiments`` subparsers."""
    p = subparsers.add_parser("dense", help="a dense target (a scan's size) fitted as it is and through its "
                                            "decimated copy")
    p.add_argument("--out", default="reports", help="report folder (default: reports)")
    p.add_argument("--shape", default="tall_heavy_man")
    p.add_argument("--subdivisions", type=int, default=3, help="times the target is subdivided (default 3: 785282 "
                                                               "vertices)")
    p.add_argument("--limits", nargs="+", default=["none", "100000"],
                   help="max_target_vertices values to compare (none: the target as it is)")
    p.set_defaults(func=cmd_dense)
    return p


def cmd_dense(args) -> int:
    limits = []
    for v in args.limits:
        if v == "none":
            limits.append(None)
        elif v.isdigit():
            limits.append(int(v))
        else:
            raise WorkbenchError(f"dense: --limits takes 'none' or vertex counts, got {v!r}")
    df = run_dense(out=args.out, shape=args.shape, subdivisions=args.subdivisions, limits=tuple(limits))
    print(df.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"wrote {args.out}/dense.csv and {args.out}/dense.md")
    return 0
