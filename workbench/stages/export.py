"""Export of a transfer (thesis section 5.3): one animated Collada character and its companions.

``export_transfer(result, outdir)`` writes, into a folder built aside and
moved into place in one rename (a failed run leaves nothing behind):

- ``character.dae``: the target's geometry, the skin controller, the
  transferred joints, the retargeted animation and the visual scene
  (Collada 1.4.1, read by pycollada and assimp);
- ``character.bvh``: the transferred skeleton and motion, with the source's
  hierarchy and channel layout (rest orientations baked, as BVH has none);
- ``character.obj``: the target mesh; ``new_source.obj``: the source's
  topology in the target's shape;
- ``landmarks.json``: the landmark pairs used; ``report.json``: counts,
  seconds per stage and quality figures (:meth:`TransferResult.report`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .._files import atomic_directory

__all__ = ["export_transfer"]


def export_transfer(result, outdir: str | os.PathLike, *, overwrite: bool = False, inputs=(),
                    extra_report: dict | None = None) -> dict:
    """Write a :class:`workbench.transfer.TransferResult` to `outdir`.

    Parameters
    ----------
    result : TransferResult
    outdir : str or PathLike
        Created; an existing non-empty folder is replaced only with `overwrite`.
    overwrite : bool, keyword-only
    inputs : sequence of paths, keyword-only
        Files the run read: refused if they lie inside `outdir`.
    extra_report : dict, keyword-only, optional
        Merged into ``report.json``.

    Returns
    -------
    dict of str to Path
        ``dae``, ``bvh`` (when there is a motion), ``obj``, ``new_source``, ``landmarks``, ``report``.
    """
    from ..io import save_character
    from ..io.obj import write_obj
    from .landmarks import save_landmarks

    outdir = Path(outdir)
    report = result.report()
    if extra_report:
        report.update(extra_report)
    with atomic_directory(outdir, overwrite=overwrite, inputs=inputs) as tmp:
        paths = save_character(result.character, tmp, stem="character")
        write_obj(tmp / "new_source.obj", result.new_source)
        save_landmarks(tmp / "landmarks.json", result.correspondence.landmarks,
                       meta={"source": result.source.name, "target": result.character.mesh.name})
        (tmp / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        names = {k: p.name for k, p in paths.items()}
    out = {k: outdir / n for k, n in names.items()}
    out.update(new_source=outdir / "new_source.obj", landmarks=outdir / "landmarks.json",
               report=outdir / "report.json")
    return out
