"""pyvista views: meshes, skeletons, weight maps, side-by-side shapes, a motion player."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Mesh, Skeleton

__all__ = ["configure", "mesh_plotter", "skeleton_polydata", "weights_plotter", "show_side_by_side",
           "screenshot", "render_frames", "motion_player"]

WINDOW_SIZE = (640, 640)
_configured = False


def _pv():
    import pyvista as pv
    return pv


def _headless() -> bool:
    return os.environ.get("PYVISTA_OFF_SCREEN", "").lower() in ("1", "true", "yes") or not os.environ.get("DISPLAY")


def configure(*, window_size: tuple[int, int] = WINDOW_SIZE, backend: str | None = None) -> str:
    """Set the pyvista theme and notebook backend once; returns the backend used.

    Headless (``PYVISTA_OFF_SCREEN=true`` or no display) renders off screen and
    shows static images; otherwise `backend` (default ``"static"``) is used.
    """
    global _configured
    pv = _pv()
    pv.global_theme.window_size = list(window_size)
    pv.global_theme.background = "white"
    pv.global_theme.color = "#d8c3a5"
    pv.global_theme.show_edges = False
    pv.global_theme.smooth_shading = True
    if _headless():
        pv.OFF_SCREEN = True
    chosen = backend or "static"
    try:
        pv.set_jupyter_backend(chosen)
    except Exception:                      # no notebook environment: backend is irrelevant
        chosen = "none"
    _configured = True
    return chosen


def _faces(F: np.ndarray) -> np.ndarray:
    return np.hstack([np.full((len(F), 1), 3), F]).ravel()


def _polydata(V: np.ndarray, F: np.ndarray):
    return _pv().PolyData(np.asarray(V, dtype=np.float64), _faces(np.asarray(F)))


def skeleton_polydata(skeleton: Skeleton, P: np.ndarray):
    """A line set: one segment per joint and parent, at joint positions ``P : (J, 3)``."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (skeleton.n_joints, 3):
        raise WorkbenchError(f"skeleton_polydata: expected P of shape ({skeleton.n_joints}, 3), got {P.shape}")
    pairs = [(int(p), j) for j, p in enumerate(skeleton.parents) if p >= 0]
    lines = np.hstack([[2, a, b] for a, b in pairs]) if pairs else np.zeros(0, dtype=np.int64)
    return _pv().PolyData(P, lines=lines)


def _plotter(shape=(1, 1), window_size=None, off_screen=None):
    if not _configured:
        configure()
    pv = _pv()
    off = _headless() if off_screen is None else off_screen
    ws = window_size or (WINDOW_SIZE[0] * shape[1], WINDOW_SIZE[1] * shape[0])
    return pv.Plotter(shape=shape, window_size=list(ws), off_screen=off)


def _front_camera(plotter, bounds: np.ndarray) -> None:
    centre = bounds.mean(axis=0)
    extent = float(np.linalg.norm(bounds[1] - bounds[0]))
    plotter.camera_position = [tuple(centre + [1.2 * extent, 0.25 * extent, 1.5 * extent]),
                               tuple(centre), (0.0, 1.0, 0.0)]


def mesh_plotter(mesh: Mesh, *, V: np.ndarray | None = None, skeleton: Skeleton | None = None,
                 joints: np.ndarray | None = None, opacity: float = 1.0, plotter=None, title: str | None = None,
                 bounds: np.ndarray | None = None):
    """A plotter showing `mesh` (or its vertices replaced by ``V : (n, 3)``) and optionally a skeleton.

    `joints : (J, 3)` are the joint positions to draw for `skeleton`.
    """
    p = plotter or _plotter()
    pts = mesh.V if V is None else V
    p.add_mesh(_polydata(pts, mesh.F), opacity=opacity, name="mesh")
    if skeleton is not None and joints is not None:
        p.add_mesh(skeleton_polydata(skeleton, joints), color="#c0392b", line_width=4, name="bones")
        p.add_points(np.asarray(joints), color="#34495e", point_size=5, render_points_as_spheres=True,
                     name="joints")
    if title:
        p.add_text(title, font_size=12, color="black")
    _front_camera(p, np.stack([pts.min(0), pts.max(0)]) if bounds is None else bounds)
    return p


def weights_plotter(mesh: Mesh, w: np.ndarray, *, title: str | None = None, cmap: str = "viridis", plotter=None):
    """A heat map of one bone's weights ``w : (n,) float`` on `mesh`."""
    w = np.asarray(w, dtype=np.float64).ravel()
    if w.shape != (mesh.n_vertices,):
        raise WorkbenchError(f"weights_plotter: expected {mesh.n_vertices} weights, got {w.shape}")
    p = plotter or _plotter()
    pd = _polydata(mesh.V, mesh.F)
    pd.point_data["weight"] = w
    p.add_mesh(pd, scalars="weight", cmap=cmap, clim=[0.0, 1.0], name="weights")
    if title:
        p.add_text(title, font_size=12, color="black")
    _front_camera(p, mesh.bounds())
    return p


def show_side_by_side(meshes: Sequence[Mesh], *, titles: Sequence[str] | None = None, skeletons=None,
                      joints=None, opacity: float = 1.0):
    """One plotter with the meshes side by side, in a common frame (one row)."""
    n = len(meshes)
    if n == 0:
        raise WorkbenchError("show_side_by_side: no meshes")
    p = _plotter(shape=(1, n))
    allb = np.stack([m.bounds() for m in meshes])
    bounds = np.stack([allb[:, 0].min(0), allb[:, 1].max(0)])
    for i, m in enumerate(meshes):
        p.subplot(0, i)
        sk = skeletons[i] if skeletons is not None else None
        jt = joints[i] if joints is not None else None
        mesh_plotter(m, skeleton=sk, joints=jt, plotter=p, title=titles[i] if titles else None, bounds=bounds,
                     opacity=opacity)
    p.link_views()
    return p


def screenshot(plotter, path: str | os.PathLike | None = None) -> np.ndarray:
    """Render `plotter` to an ``(h, w, 3) uint8`` image; also written (atomically) to `path` as PNG."""
    img = plotter.screenshot(return_img=True)
    if path is not None:
        from PIL import Image
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        with atomic_write(path, "wb") as fh:
            fh.write(buf.getvalue())
    return img


def render_frames(mesh: Mesh, frames_V: np.ndarray, paths: Sequence[str | os.PathLike], *,
                  skeleton: Skeleton | None = None, frames_joints: np.ndarray | None = None,
                  title: str | None = None, labels: Sequence[str] | None = None,
                  opacity: float = 1.0) -> list[Path]:
    """Render posed vertices ``frames_V : (k, n, 3)`` to one PNG per frame.

    The camera is fixed over all frames (it frames their union), so motion is
    visible. `frames_joints : (k, J, 3)` draws the skeleton too (use
    ``opacity < 1`` to see it through the skin); `labels` are the frame
    captions (default: the index in `frames_V`).
    """
    frames_V = np.asarray(frames_V, dtype=np.float64)
    if frames_V.ndim != 3 or frames_V.shape[1:] != (mesh.n_vertices, 3) or len(frames_V) != len(paths):
        raise WorkbenchError(f"render_frames: expected ({len(paths)}, {mesh.n_vertices}, 3) vertices, "
                             f"got {frames_V.shape}")
    bounds = np.stack([frames_V.min(axis=(0, 1)), frames_V.max(axis=(0, 1))])
    out = []
    for k, path in enumerate(paths):
        p = _plotter()
        jt = None if frames_joints is None else frames_joints[k]
        label = labels[k] if labels is not None else f"frame {k}"
        mesh_plotter(mesh, V=frames_V[k], skeleton=skeleton, joints=jt, plotter=p, opacity=opacity,
                     title=f"{title or ''} {label}".strip(), bounds=bounds)
        screenshot(p, path)
        p.close()
        out.append(Path(path))
    return out


def motion_player(mesh: Mesh, frames_V: np.ndarray, *, skeleton: Skeleton | None = None,
                  frames_joints: np.ndarray | None = None, fps: float = 30.0, window_size=(480, 480)):
    """An ipywidgets player (Play + slider) showing posed vertices ``frames_V : (k, n, 3)``.

    Each frame is rendered off screen into an image widget, so it plays in any
    Jupyter front end. Returns the widget box; ``box.show_frame(i)`` renders frame ``i``.
    """
    import ipywidgets as widgets

    frames_V = np.asarray(frames_V, dtype=np.float64)
    k = len(frames_V)
    bounds = np.stack([frames_V.min(axis=(0, 1)), frames_V.max(axis=(0, 1))])
    p = _plotter(window_size=window_size, off_screen=True)
    mesh_plotter(mesh, V=frames_V[0], skeleton=skeleton,
                 joints=None if frames_joints is None else frames_joints[0], plotter=p, bounds=bounds)
    surface = p.actors["mesh"].mapper.dataset
    bones = p.actors["bones"].mapper.dataset if "bones" in p.actors else None
    dots = p.actors["joints"].mapper.dataset if "joints" in p.actors else None
    image = widgets.Image(format="png", width=window_size[0], height=window_size[1])
    play = widgets.Play(min=0, max=k - 1, step=1, interval=int(1000 / fps), description="play")
    slider = widgets.IntSlider(min=0, max=k - 1, description="frame")
    widgets.jslink((play, "value"), (slider, "value"))

    def show_frame(i: int) -> bytes:
        surface.points = frames_V[i]
        if bones is not None:
            bones.points = frames_joints[i]
            dots.points = frames_joints[i]
        if "Normals" in surface.point_data:             # smooth shading: keep the lighting right
            surface.compute_normals(cell_normals=False, split_vertices=False, inplace=True)
        p.render()
        img = p.screenshot(return_img=True)
        from PIL import Image
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        png = buf.getvalue()
        image.value = png
        return png

    slider.observe(lambda change: show_frame(change["new"]), names="value")
    show_frame(0)
    box = widgets.VBox([widgets.HBox([play, slider]), image])
    box.show_frame = show_frame
    return box
