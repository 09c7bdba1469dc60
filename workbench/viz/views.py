"""pyvista views: meshes, skeletons, weight maps, side-by-side shapes, a motion player."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import io
import os
import threading
from pathlib import Path
from typing import Sequence

import numpy as np

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Mesh, Skeleton
from ..progress import in_kernel as _in_kernel

__all__ = ["configure", "mesh_plotter", "skeleton_polydata", "weights_plotter", "show_side_by_side",
           "screenshot", "render_frames", "motion_player", "scalar_plotter", "show_scalars_side_by_side",
           "overlay_plotter", "show_overlays_side_by_side", "landmarks_plotter", "add_markers", "marker_radius",
           "OVERLAY_COLORS",
           "skeleton_side_by_side", "weights_side_by_side", "weights_browser", "poses_side_by_side",
           "motion_player_side_by_side", "CATEGORY_COLORS", "REFERENCE_COLOR"]

WINDOW_SIZE = (640, 640)
#: pyvista's Jupyter backends served by a trame server; mouse picking fires in "trame" and "server"
#: (server-side rendering), not in "client" (vtk.js renders in the browser)
TRAME_BACKENDS = ("trame", "server", "client")
_configured = False
_backend: str | None = None
_main_loop = None                  # the kernel's asyncio loop (main thread), see on_main_thread
_TRUE = ("1", "true", "yes", "on")


def _pv():
    import pyvista as pv
    return pv


def _off_screen_requested() -> bool:
    """``PYVISTA_OFF_SCREEN=true``: the run is headless by request (tests, CI, the CLI)."""
    return os.environ.get("PYVISTA_OFF_SCREEN", "").strip().lower() in _TRUE


def _headless() -> bool:
    """Render off screen: requested, or there is no display to open a window on."""
    return _off_screen_requested() or not os.environ.get("DISPLAY")


def _trame_installed() -> bool:
    """Whether pyvista's trame backend is installed (``trame-pyvista[jupyter]``), without importing it."""
    import importlib.util
    return all(importlib.util.find_spec(m) is not None for m in ("trame_pyvista", "trame_vtk", "anywidget"))


def _server_proxy_settings(pv) -> None:
    """Route the trame views through Jupyter Server (``jupyter-server-proxy``) when it is there.

    The trame server listens on a port of the kernel's machine (127.0.0.1).
    Through the proxy the view's iframe reaches it at
    ``/proxy/<port>/index.html`` on JupyterLab's own address and login, so it
    also works when JupyterLab is reached through a tunnel. The proxy is used
    when a Jupyter Server started this kernel (it sets ``JPY_SESSION_NAME``)
    and ``jupyter-server-proxy`` is installed beside it; explicit pyvista
    settings (``PYVISTA_TRAME_SERVER_PROXY_PREFIX``,
    ``PYVISTA_TRAME_JUPYTER_MODE``, JupyterHub's prefix) win. Otherwise
    (e.g. VS Code's kernels) the iframe points at ``localhost:<port>``, which
    a browser on the same machine reaches. A server with a ``base_url``
    other than ``/`` needs ``PYVISTA_TRAME_SERVER_PROXY_PREFIX=<base_url>proxy/``.
    """
    import importlib.util
    if any(k in os.environ for k in ("PYVISTA_TRAME_SERVER_PROXY_PREFIX", "PYVISTA_TRAME_JUPYTER_MODE",
                                     "JUPYTERHUB_SERVICE_PREFIX")):
        return
    if "JPY_SESSION_NAME" in os.environ and importlib.util.find_spec("jupyter_server_proxy") is not None:
        pv.global_theme.trame.server_proxy_enabled = True
        pv.global_theme.trame.server_proxy_prefix = "/proxy/"


def _skip_vtk_wasm() -> None:
    """Keep trame's VTK.wasm view out of the trame server the views start.

    trame-pyvista's server loads ``trame.widgets.vtklocal`` when it can, and
    that module's set-up downloads VTK.wasm (tens of MB, from the internet)
    at every server start until it has it; offline, the failed download
    prints a traceback into a notebook cell. The wasm view is a rendering
    mode the workbench does not use (server-side rendering is where picking
    works), so the module is made unimportable unless something imported it
    already.
    """
    import sys
    if "trame.widgets.vtklocal" not in sys.modules:
        sys.modules["trame.widgets.vtklocal"] = None       # `from trame.widgets import vtklocal` -> ImportError


def _prefer_egl() -> None:
    """Without a display, render with EGL directly: VTK's default tries X first and warns in every notebook.

    Only where EGL has a driver (libglvnd's loader and a vendor such as Mesa's,
    Debian's ``libegl1``); elsewhere VTK keeps its own order (X, EGL, OSMesa).
    """
    if os.environ.get("DISPLAY") or "VTK_DEFAULT_OPENGL_WINDOW" in os.environ:
        return
    import ctypes.util
    vendors = [p for d in ("/usr/share/glvnd/egl_vendor.d", "/etc/glvnd/egl_vendor.d")
               if os.path.isdir(d) for p in os.listdir(d) if p.endswith(".json")]
    if ctypes.util.find_library("EGL") and vendors:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def choose_backend() -> str:
    """The notebook backend :func:`configure` picks by default.

    ``"trame"`` (server-rendered, interactive: rotate, zoom, pick points)
    inside a Jupyter kernel when trame is installed; ``"static"`` (PNG images)
    when headless by request (``PYVISTA_OFF_SCREEN=true``), outside a kernel,
    or without trame.
    """
    if _off_screen_requested() or not _in_kernel() or not _trame_installed():
        return "static"
    return "trame"


def configure(*, window_size: tuple[int, int] = WINDOW_SIZE, backend: str | None = None) -> str:
    """Set the pyvista theme, rendering and notebook backend; returns the backend used.

    Parameters
    ----------
    window_size : (w, h), keyword-only
        Default pixels of a single view (the side-by-side views multiply it).
    backend : str, optional, keyword-only
        A pyvista Jupyter backend (``"trame"``, ``"static"``, ...). Default
        :func:`choose_backend`: ``"trame"`` in a Jupyter kernel (JupyterLab),
        the only pyvista mode in which mouse picking fires, so
        :class:`~workbench.viz.LandmarkPicker` works; ``"static"`` images
        when ``PYVISTA_OFF_SCREEN=true`` (tests, CI) or outside a kernel.

    Returns
    -------
    str
        The backend set, or ``"none"`` when pyvista could not set one (no
        IPython).

    Notes
    -----
    The theme is fixed (white background, one skin colour, smooth shading)
    so pictures compare across notebooks. Rendering is off screen when
    requested or without a display (in JupyterLab the trame server renders
    off screen and streams images to the browser). In the trame backend the
    views are served through ``jupyter-server-proxy`` when JupyterLab runs
    the kernel and the proxy is installed, else straight from the trame
    server's local port.
    """
    global _configured, _backend
    _remember_main_loop()
    _prefer_egl()
    pv = _pv()
    pv.global_theme.window_size = list(window_size)
    pv.global_theme.background = "white"
    pv.global_theme.color = "#d8c3a5"
    pv.global_theme.show_edges = False
    pv.global_theme.smooth_shading = True
    if _headless():
        pv.OFF_SCREEN = True
    chosen = (backend or choose_backend()).lower()
    if chosen in TRAME_BACKENDS:
        _server_proxy_settings(pv)
        _skip_vtk_wasm()
    try:
        pv.set_jupyter_backend(chosen)
    except ImportError:
        if backend is not None and chosen in TRAME_BACKENDS:
            raise ImportError(f"viz.configure(backend={backend!r}) needs pyvista's trame backend: "
                              "pip install -e '.[notebook]' (or 'pyvista[jupyter]')") from None
        chosen = "none"                    # no IPython: no notebook, the backend is irrelevant
    _configured = True
    _backend = chosen
    return chosen


def _remember_main_loop() -> None:
    """Keep the kernel's event loop (running in the main thread while a cell runs) for :func:`on_main_thread`."""
    global _main_loop
    if threading.current_thread() is threading.main_thread():
        try:
            _main_loop = asyncio.get_running_loop()
        except RuntimeError:                       # a plain interpreter: no loop, callbacks run where they are
            pass


def on_main_thread(fn, *, coalesce: bool = False):
    """Wrap a widget callback that renders so that it runs on the main thread.

    JupyterLab 4 with ipykernel 7 may deliver widget messages on a kernel
    *subshell* thread, but an off-screen OpenGL context (VTK's EGL / OSMesa
    render windows) is current in the thread that rendered last: rendering a
    plotter from another thread gives black pictures, or worse. A call from
    the main thread runs at once (and so do all calls outside a kernel); a
    call from another thread is queued on the kernel's event loop, which
    runs it between cells, and returns None.

    Parameters
    ----------
    fn : callable
    coalesce : bool, keyword-only
        Keep only the latest queued call (a playing slider skips frames
        rather than falling behind); else every call runs, in order (buttons).
    """
    latest: list = []
    lock = threading.Lock()

    def run_latest():
        with lock:
            call = latest.pop() if latest else None
            latest.clear()
        if call is not None:
            fn(*call[0], **call[1])

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        loop = _main_loop
        if threading.current_thread() is threading.main_thread() or loop is None or loop.is_closed():
            return fn(*args, **kwargs)
        if not coalesce:
            loop.call_soon_threadsafe(functools.partial(fn, *args, **kwargs))
            return None
        with lock:
            queued = bool(latest)
            latest[:] = [(args, kwargs)]
        if not queued:
            loop.call_soon_threadsafe(run_latest)
        return None

    return wrapper


def current_backend() -> str:
    """The backend :func:`configure` set (configuring with the defaults first if it has not run)."""
    if not _configured:
        configure()
    return _backend or "none"


__all__ += ["choose_backend", "current_backend", "on_main_thread", "TRAME_BACKENDS"]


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
    _remember_main_loop()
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


def _keep_in_depth_range(plotter) -> None:
    """Fit each camera's near and far planes to what moved (the camera itself stays where it is).

    The clipping range is set at the first render; a character walking
    towards or away from the camera leaves it and is cut away (the walk's
    second half vanished) unless it is reset before each frame.
    """
    for renderer in plotter.renderers:
        renderer.ResetCameraClippingRange()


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
        _keep_in_depth_range(p)
        p.render()
        img = p.screenshot(return_img=True)
        from PIL import Image
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        png = buf.getvalue()
        image.value = png
        return png

    slider.observe(on_main_thread(lambda change: show_frame(change["new"]), coalesce=True), names="value")
    show_frame(0)
    box = widgets.VBox([widgets.HBox([play, slider]), image])
    box.show_frame = show_frame
    return box


# ------------------------------------------------------------------ correspondence views
#: the two colours of overlaid meshes: source (warm) and target (cool)
OVERLAY_COLORS = ("#e08a3c", "#3f7fbf")


def _check_values(mesh: Mesh, values, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.shape != (mesh.n_vertices,):
        raise WorkbenchError(f"{what}: expected {mesh.n_vertices} values (one per vertex), got shape "
                             f"{np.shape(values)}")
    if not np.all(np.isfinite(v)):
        raise WorkbenchError(f"{what}: non-finite value at vertex {int(np.flatnonzero(~np.isfinite(v))[0])}")
    return v


def _union_bounds(meshes: Sequence[Mesh]) -> np.ndarray:
    allb = np.stack([m.bounds() for m in meshes])
    return np.stack([allb[:, 0].min(0), allb[:, 1].max(0)])


def scalar_plotter(mesh: Mesh, values: np.ndarray, *, clim: tuple[float, float] | None = None,
                   cmap: str = "YlOrRd", title: str | None = None, scalar_bar_title: str = "value",
                   show_scalar_bar: bool = True, plotter=None, bounds: np.ndarray | None = None):
    """A heat map of any per-vertex quantity ``values : (n,) float`` on `mesh`.

    Parameters
    ----------
    mesh : Mesh
        ``n`` vertices.
    values : (n,) array_like of float
        One finite value per vertex (an error, a distance...; computed elsewhere).
    clim : (lo, hi), optional, keyword-only
        Colour range; default the values' range.
    cmap : str, keyword-only
        A matplotlib colour map name; the default (light yellow to dark red)
        keeps low values light, so the body's shading stays readable.
    title, scalar_bar_title : str, keyword-only
    show_scalar_bar : bool, keyword-only
    plotter : pyvista.Plotter, optional, keyword-only
        Draw into this plotter's active subplot.
    bounds : (2, 3) float64, optional, keyword-only
        Frame the camera on these bounds (default: the mesh's).

    Returns
    -------
    pyvista.Plotter
    """
    v = _check_values(mesh, values, "scalar_plotter")
    lo, hi = (float(v.min()), float(v.max())) if clim is None else (float(clim[0]), float(clim[1]))
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise WorkbenchError(f"scalar_plotter: clim must be two finite numbers lo <= hi, got {clim!r}")
    if hi == lo:
        hi = lo + 1.0
    p = plotter or _plotter()
    pd = _polydata(mesh.V, mesh.F)
    pd.point_data[scalar_bar_title] = v
    p.add_mesh(pd, scalars=scalar_bar_title, cmap=cmap, clim=[lo, hi], show_scalar_bar=False, name="scalars")
    if show_scalar_bar:
        bar = p.add_scalar_bar(title=scalar_bar_title, color="black", fmt="%.2g", vertical=False, n_labels=5,
                               position_x=0.2, position_y=0.03, width=0.6, height=0.07, title_font_size=14,
                               label_font_size=12)
        bar.SetTextPositionToPrecedeScalarBar()             # numbers under the bar, title above
    if title:
        p.add_text(title, font_size=11, color="black")
    _front_camera(p, mesh.bounds() if bounds is None else bounds)
    return p


def show_scalars_side_by_side(meshes: Sequence[Mesh], values: Sequence[np.ndarray], *,
                              titles: Sequence[str] | None = None, clim: tuple[float, float] | None = None,
                              cmap: str = "YlOrRd", scalar_bar_title: str = "value",
                              window_size: tuple[int, int] | None = None):
    """Heat maps of per-vertex values on several meshes, one colour range, one row.

    Parameters
    ----------
    meshes : sequence of Mesh
        ``k`` meshes (any topologies).
    values : sequence of (n_i,) float arrays
        ``values[i]`` has one value per vertex of ``meshes[i]``.
    titles : sequence of str, optional, keyword-only
    clim : (lo, hi), optional, keyword-only
        Shared colour range (default: the range of all values), so the panels compare.
    cmap, scalar_bar_title : str, keyword-only
        One scalar bar is drawn, under the last panel.
    window_size : (w, h), optional, keyword-only
        Default 400 x 640 pixels per panel.

    Returns
    -------
    pyvista.Plotter
    """
    n = len(meshes)
    if n == 0 or len(values) != n:
        raise WorkbenchError(f"show_scalars_side_by_side: expected as many value arrays as meshes "
                             f"(>= 1), got {len(values)} for {n} meshes")
    vals = [_check_values(m, v, f"show_scalars_side_by_side: values[{i}]")
            for i, (m, v) in enumerate(zip(meshes, values))]
    if clim is None:
        clim = (min(float(v.min()) for v in vals), max(float(v.max()) for v in vals))
    p = _plotter(shape=(1, n), window_size=window_size or (400 * n, 640))
    for i, (m, v) in enumerate(zip(meshes, vals)):
        p.subplot(0, i)
        scalar_plotter(m, v, clim=clim, cmap=cmap, title=titles[i] if titles else None,
                       scalar_bar_title=scalar_bar_title, show_scalar_bar=(i == n - 1), plotter=p)
    return p


def overlay_plotter(meshes: Sequence[Mesh], *, colors: Sequence[str] | None = None,
                    labels: Sequence[str] | None = None, opacity: float = 0.6, title: str | None = None,
                    plotter=None, bounds: np.ndarray | None = None):
    """Several meshes in one view, one colour each (e.g. a source over its target).

    Parameters
    ----------
    meshes : sequence of Mesh
        Drawn in their own coordinates, so a misalignment shows.
    colors : sequence of str, optional, keyword-only
        Default :data:`OVERLAY_COLORS` (source warm, target cool).
    labels : sequence of str, optional, keyword-only
        A name per mesh, written in its colour in a corner (up to 4).
    opacity : float, keyword-only
        In ``[0, 1]``.
    title : str, optional, keyword-only
    plotter : pyvista.Plotter, optional, keyword-only
    bounds : (2, 3) float64, optional, keyword-only
        Camera framing (default: the union of the meshes' bounds).

    Returns
    -------
    pyvista.Plotter
    """
    if len(meshes) == 0:
        raise WorkbenchError("overlay_plotter: no meshes")
    colors = list(colors) if colors is not None else list(OVERLAY_COLORS)
    if len(colors) < len(meshes):
        raise WorkbenchError(f"overlay_plotter: {len(meshes)} meshes but {len(colors)} colours")
    if not 0 <= opacity <= 1:
        raise WorkbenchError(f"overlay_plotter: opacity must be in [0, 1], got {opacity}")
    p = plotter or _plotter()
    for i, m in enumerate(meshes):
        p.add_mesh(_polydata(m.V, m.F), color=colors[i], opacity=opacity, name=f"overlay{i}")
    if labels:
        # coloured words in the corners (pyvista's legend is placed outside a subplot's viewport)
        corners = ("lower_left", "lower_right", "upper_right", "lower_edge")
        for i, lab in enumerate(labels[: len(corners)]):
            p.add_text(str(lab), position=corners[i], font_size=12, color=colors[i], name=f"overlay-label{i}")
    if title:
        p.add_text(title, font_size=11, color="black")
    _front_camera(p, _union_bounds(meshes) if bounds is None else bounds)
    return p


def show_overlays_side_by_side(groups: Sequence[Sequence[Mesh]], *, titles: Sequence[str] | None = None,
                               colors: Sequence[str] | None = None, labels: Sequence[str] | None = None,
                               opacity: float = 0.6, window_size: tuple[int, int] | None = None):
    """Panels of overlaid meshes (:func:`overlay_plotter`), one row, e.g. before / after alignment.

    Parameters
    ----------
    groups : sequence of sequences of Mesh
        ``groups[i]`` are the meshes overlaid in panel ``i``.
    titles : sequence of str, optional, keyword-only
    colors, labels : sequences of str, optional, keyword-only
        The same for every panel (the legend is drawn in the last one).
    opacity : float, keyword-only
    window_size : (w, h), optional, keyword-only

    Returns
    -------
    pyvista.Plotter
    """
    n = len(groups)
    if n == 0:
        raise WorkbenchError("show_overlays_side_by_side: no panels")
    p = _plotter(shape=(1, n), window_size=window_size or (560 * n, 640))
    for i, g in enumerate(groups):
        p.subplot(0, i)
        overlay_plotter(g, colors=colors, labels=labels if i == n - 1 else None, opacity=opacity,
                        title=titles[i] if titles else None, plotter=p)
    return p


def marker_radius(mesh: Mesh, *, fraction: float = 0.006) -> float:
    """A marker sphere's radius for `mesh`: `fraction` of its bounding-box diagonal."""
    if not (np.isfinite(fraction) and fraction > 0):
        raise WorkbenchError(f"marker_radius: fraction must be a positive number, got {fraction!r}")
    return float(fraction * np.linalg.norm(np.ptp(mesh.V, axis=0)) or fraction)


def add_markers(plotter, P: np.ndarray, *, radius: float, color: str = "#c0392b", labels=None,
                name: str = "markers", font_size: int = 12, scalars: np.ndarray | None = None,
                cmap: str = "tab20", clim=None) -> None:
    """Draw points ``P : (k, 3)`` as small spheres (not pickable), optionally labelled.

    Parameters
    ----------
    plotter : pyvista.Plotter
        Into its active subplot; an earlier drawing called `name` in that
        subplot is replaced, and ``k = 0`` removes it.
    P : (k, 3) float64
    radius : float, keyword-only
        Sphere radius (see :func:`marker_radius`).
    color : str, keyword-only
        Used when `scalars` is None.
    labels : sequence of str, optional, keyword-only
        One per point (e.g. the pair numbers).
    name : str, keyword-only
    font_size : int, keyword-only
    scalars : (k,) float64, optional, keyword-only
        Colour the spheres by value with `cmap` (e.g. the pair number, so a pair
        has the same colour on both meshes).
    cmap : str, keyword-only
    clim : (lo, hi), optional, keyword-only
    """
    pv = _pv()
    P = np.asarray(P, dtype=np.float64)
    if P.size == 0:
        P = P.reshape(0, 3)
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise WorkbenchError(f"add_markers: expected finite points of shape (k, 3), got {P.shape}")
    if labels is not None and len(labels) != len(P):
        raise WorkbenchError(f"add_markers: {len(P)} points but {len(labels)} labels")
    if not (np.isfinite(radius) and radius > 0):
        raise WorkbenchError(f"add_markers: radius must be a positive number, got {radius!r}")
    # pyvista removes labels by name in every subplot: make the name the subplot's own
    name = f"{name}@{plotter.renderers.active_index}"
    if len(P) == 0:
        plotter.remove_actor(name, render=False)
        plotter.remove_actor(name + "-labels", render=False)
        return
    cloud = pv.PolyData(P)
    kw = {"color": color}
    if scalars is not None:
        cloud.point_data["marker"] = np.asarray(scalars, dtype=np.float64)
        kw = {"scalars": "marker", "cmap": cmap, "show_scalar_bar": False,
              "clim": clim if clim is not None else [0.0, max(1.0, float(np.max(scalars)))]}
    glyphs = cloud.glyph(geom=pv.Sphere(radius=radius, theta_resolution=12, phi_resolution=12),
                         scale=False, orient=False)
    plotter.add_mesh(glyphs, pickable=False, reset_camera=False, name=name, smooth_shading=True, **kw)
    if labels is not None:
        plotter.add_point_labels(P, [str(s) for s in labels], font_size=font_size, show_points=False,
                                 shape_opacity=0.25, always_visible=True, name=name + "-labels",
                                 reset_camera=False, text_color="black", margin=1)
    else:
        plotter.remove_actor(name + "-labels", render=False)


def landmarks_plotter(source: Mesh, target: Mesh, landmarks, *, labels=None, titles=("source", "target"),
                      show_labels: bool = True, opacity: float = 1.0, radius_fraction: float = 0.006):
    """Landmark pairs on both meshes, side by side: numbered spheres, one colour per pair.

    Parameters
    ----------
    source, target : Mesh
    landmarks : Landmarks
        ``K`` pairs on `source` / `target` (their positions are evaluated
        from the stored face + barycentric coordinates).
    labels : sequence of str, optional, keyword-only
        ``K`` labels (default the pair numbers 0..K-1).
    titles : (str, str), keyword-only
    show_labels : bool, keyword-only
    opacity : float, keyword-only
        Of the meshes (lower it to see points on the far side).
    radius_fraction : float, keyword-only
        Sphere radius as a fraction of each mesh's bounding-box diagonal.

    Returns
    -------
    pyvista.Plotter
        Shape (1, 2).
    """
    from ..model import Landmarks
    if not isinstance(landmarks, Landmarks):
        raise WorkbenchError(f"landmarks_plotter: expected Landmarks, got {type(landmarks).__name__}")
    K = len(landmarks)
    if labels is not None and len(labels) != K:
        raise WorkbenchError(f"landmarks_plotter: {K} landmarks but {len(labels)} labels")
    Ps, Pt = landmarks.positions(source, target)
    text = [str(k) for k in range(K)] if labels is None else list(labels)
    p = _plotter(shape=(1, 2), window_size=(1100, 720))
    for i, (mesh, P) in enumerate(((source, Ps), (target, Pt))):
        p.subplot(0, i)
        mesh_plotter(mesh, plotter=p, opacity=opacity, title=titles[i] if titles else None)
        add_markers(p, P, radius=marker_radius(mesh, fraction=radius_fraction), labels=text if show_labels else None,
                    scalars=np.arange(K), clim=[0, max(K - 1, 1)], name="landmarks", font_size=10)
    return p


# ------------------------------------------------------------------ transfer views (skeleton, skin, motion)
#: colours of the joint categories drawn by :func:`skeleton_side_by_side` (cycled for more categories)
CATEGORY_COLORS = ("#34495e", "#e67e22", "#8e44ad", "#16a085", "#c0392b", "#2980b9")
#: colour of a reference (e.g. true) skeleton drawn over a result
REFERENCE_COLOR = "#27ae60"


def _check_points(P, n: int, what: str) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (n, 3):
        raise WorkbenchError(f"{what}: expected shape ({n}, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise WorkbenchError(f"{what}: non-finite position at row {int(np.flatnonzero(~np.isfinite(P).all(1))[0])}")
    return P


def _check_count(seq, n: int, what: str, name: str) -> None:
    if seq is not None and len(seq) != n:
        raise WorkbenchError(f"{what}: expected {n} {name}, got {len(seq)}")


def _png(img: np.ndarray) -> bytes:
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def _bounds_of(points: Sequence[np.ndarray]) -> np.ndarray:
    lo = np.min([np.asarray(P).reshape(-1, 3).min(0) for P in points], axis=0)
    hi = np.max([np.asarray(P).reshape(-1, 3).max(0) for P in points], axis=0)
    return np.stack([lo, hi])


def _panel_title(p, text: str, font_size: int = 10) -> None:
    """A title in the active panel's upper-left corner, the same size in every panel.

    (pyvista's corner text rescales with the viewport, so panels of a grid
    would get titles of different sizes.)
    """
    actor = p.add_text(text, position=(0.02, 0.98), viewport=True, font_size=font_size, color="black",
                       name="title")
    actor.GetTextProperty().SetVerticalJustificationToTop()


def skeleton_side_by_side(meshes: Sequence[Mesh], skeletons: Sequence[Skeleton], joints: Sequence[np.ndarray], *,
                          titles: Sequence[str] | None = None, categories: Sequence | None = None,
                          reference_joints: Sequence | None = None, reference_label: str = "reference",
                          opacity: float = 0.3, share_frame: bool = True, point_size: float = 7.0,
                          window_size: tuple[int, int] | None = None):
    """Skeletons over their (semi-transparent) meshes, one panel each, one row.

    Parameters
    ----------
    meshes : sequence of Mesh
        ``k`` meshes, e.g. a source and the target it was transferred to.
    skeletons : sequence of Skeleton
        ``skeletons[i]`` has ``J_i`` joints (its parents give the bones).
    joints : sequence of (J_i, 3) float arrays
        Joint world positions (computed elsewhere, e.g. ``skinning.joint_positions``).
    titles : sequence of str, optional, keyword-only
    categories : sequence of ((J_i,) str or None), optional, keyword-only
        A label per joint (e.g. how it was placed); each label gets a colour of
        :data:`CATEGORY_COLORS` (the same label the same colour in every
        panel) and a coloured word in the panel's lower corner.
    reference_joints : sequence of ((J_i, 3) float or None), optional, keyword-only
        A second set of positions for the same skeleton (e.g. the true rig),
        drawn as thin :data:`REFERENCE_COLOR` bones under the result.
    reference_label : str, keyword-only
        Its word in the corner.
    opacity : float, keyword-only
        Of the meshes, in ``[0, 1]`` (low, so the bones show through).
    share_frame : bool, keyword-only
        One camera framing all meshes (their relative sizes show); else each
        panel frames its own mesh.
    point_size : float, keyword-only
        Joint dots, in pixels.
    window_size : (w, h), optional, keyword-only
        Default 420 x 640 pixels per panel.

    Returns
    -------
    pyvista.Plotter
        Shape ``(1, k)``. In each panel the actors are ``mesh``, ``bones``,
        one ``joints-<label>`` per category (or ``joints``), and
        ``reference-bones`` / ``reference-joints`` when given.
    """
    k = len(meshes)
    if k == 0:
        raise WorkbenchError("skeleton_side_by_side: no meshes")
    what = "skeleton_side_by_side"
    _check_count(skeletons, k, what, "skeletons")
    _check_count(joints, k, what, "joint arrays")
    _check_count(titles, k, what, "titles")
    _check_count(categories, k, what, "category arrays")
    _check_count(reference_joints, k, what, "reference joint arrays")
    if not 0 <= opacity <= 1:
        raise WorkbenchError(f"{what}: opacity must be in [0, 1], got {opacity}")
    P = [_check_points(jt, sk.n_joints, f"{what}: joints[{i}]") for i, (sk, jt) in enumerate(zip(skeletons, joints))]
    cats = [None] * k if categories is None else [None if c is None else np.asarray(c).astype(str) for c in categories]
    for i, c in enumerate(cats):
        if c is not None and c.shape != (skeletons[i].n_joints,):
            raise WorkbenchError(f"{what}: categories[{i}]: expected {skeletons[i].n_joints} labels, got {c.shape}")
    refs = [None] * k if reference_joints is None else [
        None if r is None else _check_points(r, skeletons[i].n_joints, f"{what}: reference_joints[{i}]")
        for i, r in enumerate(reference_joints)]
    labels = sorted({str(x) for c in cats if c is not None for x in c})
    colour = {lab: CATEGORY_COLORS[n % len(CATEGORY_COLORS)] for n, lab in enumerate(labels)}
    shared = _bounds_of([m.V for m in meshes] + P) if share_frame else None
    p = _plotter(shape=(1, k), window_size=window_size or (420 * k, 640))
    for i, (m, sk) in enumerate(zip(meshes, skeletons)):
        p.subplot(0, i)
        p.add_mesh(_polydata(m.V, m.F), opacity=opacity, name="mesh")
        if refs[i] is not None:
            p.add_mesh(skeleton_polydata(sk, refs[i]), color=REFERENCE_COLOR, line_width=2, name="reference-bones")
            p.add_points(refs[i], color=REFERENCE_COLOR, point_size=max(2.0, point_size - 2),
                         render_points_as_spheres=True, name="reference-joints")
        p.add_mesh(skeleton_polydata(sk, P[i]), color="#c0392b", line_width=4, name="bones")
        if cats[i] is None:
            p.add_points(P[i], color=CATEGORY_COLORS[0], point_size=point_size, render_points_as_spheres=True,
                         name="joints")
        else:
            for lab in labels:
                sel = cats[i] == lab
                if sel.any():
                    p.add_points(P[i][sel], color=colour[lab], point_size=point_size,
                                 render_points_as_spheres=True, name=f"joints-{lab}")
            words = [lab for lab in labels if (cats[i] == lab).any()]
            for n, lab in enumerate(reversed(words)):     # "label: count" in its colour, bottom-left, stacked
                p.add_text(f"{lab}: {int((cats[i] == lab).sum())}", position=(6, 6 + 18 * n), font_size=9,
                           color=colour[lab], name=f"category-{lab}")
        if refs[i] is not None:
            p.add_text(reference_label, position="lower_right", font_size=9, color=REFERENCE_COLOR,
                       name="reference-label")
        if titles:
            _panel_title(p, titles[i], font_size=11)
        _front_camera(p, shared if shared is not None else _bounds_of([m.V, P[i]]))
    if share_frame:
        p.link_views()
    return p


def _weight_column(W, j: int, n: int, what: str) -> np.ndarray:
    import scipy.sparse as sp
    if sp.issparse(W):
        w = np.asarray(W[:, [j]].toarray(), dtype=np.float64).ravel()
    else:
        w = np.asarray(W, dtype=np.float64)[:, j]
    if w.shape != (n,):
        raise WorkbenchError(f"{what}: expected {n} weight rows, got {w.shape}")
    return w


def _weight_panel(p, mesh: Mesh, w: np.ndarray, cmap: str, title: str | None, bar: bool, bounds=None):
    pd = _polydata(mesh.V, mesh.F)
    pd.point_data["weight"] = w
    actor = p.add_mesh(pd, scalars="weight", cmap=cmap, clim=[0.0, 1.0], show_scalar_bar=False, name="weights")
    if bar:
        b = p.add_scalar_bar(title="weight", color="black", fmt="%.1f", vertical=False, n_labels=3,
                             position_x=0.15, position_y=0.03, width=0.7, height=0.07, title_font_size=12,
                             label_font_size=10)
        b.SetTextPositionToPrecedeScalarBar()
    if title:
        _panel_title(p, title)
    _front_camera(p, mesh.bounds() if bounds is None else bounds)
    return actor


def weights_side_by_side(meshes: Sequence[Mesh], weights: Sequence[Sequence[np.ndarray]], *,
                         titles: Sequence[str] | None = None, row_labels: Sequence[str] | None = None,
                         cmap: str = "viridis", share_frame: bool = False,
                         panel_size: tuple[int, int] = (300, 440)):
    """A grid of one-bone weight heat maps: a row per bone, a column per mesh (or method).

    Parameters
    ----------
    meshes : sequence of Mesh
        ``k`` meshes, one per column (the same mesh may appear in several
        columns, e.g. a target skinned by different methods).
    weights : sequence of sequences of (n_c,) float arrays
        ``weights[r][c]`` is one bone's weight at each vertex of ``meshes[c]``
        (computed elsewhere), drawn on the fixed range ``[0, 1]``.
    titles : sequence of str, optional, keyword-only
        One per column.
    row_labels : sequence of str, optional, keyword-only
        One per row (e.g. the bone's name), written under the column title.
    cmap : str, keyword-only
    share_frame : bool, keyword-only
        One camera framing all meshes; by default each panel frames its mesh,
        so small and large bodies fill their panels alike.
    panel_size : (w, h), keyword-only
        Pixels per panel.

    Returns
    -------
    pyvista.Plotter
        Shape ``(rows, k)``; one scalar bar, in the last panel.
    """
    what = "weights_side_by_side"
    k, rows = len(meshes), len(weights)
    if k == 0 or rows == 0:
        raise WorkbenchError(f"{what}: expected at least one mesh and one row of weights")
    _check_count(titles, k, what, "titles")
    _check_count(row_labels, rows, what, "row labels")
    vals = []
    for r, row in enumerate(weights):
        if len(row) != k:
            raise WorkbenchError(f"{what}: weights[{r}] has {len(row)} arrays for {k} meshes")
        vals.append([_check_values(m, w, f"{what}: weights[{r}][{c}]") for c, (m, w) in enumerate(zip(meshes, row))])
    shared = _union_bounds(meshes) if share_frame else None
    p = _plotter(shape=(rows, k), window_size=(panel_size[0] * k, panel_size[1] * rows))
    for r in range(rows):
        for c, m in enumerate(meshes):
            p.subplot(r, c)
            parts = [titles[c] if titles else None, row_labels[r] if row_labels else None]
            _weight_panel(p, m, vals[r][c], cmap, "\n".join(s for s in parts if s) or None,
                          bar=(r == rows - 1 and c == k - 1), bounds=shared)
    return p


def weights_browser(meshes: Sequence[Mesh], weights: Sequence, names: Sequence[str], *,
                    titles: Sequence[str] | None = None, options: Sequence[str] | None = None,
                    bone: str | None = None, cmap: str = "viridis", panel_size: tuple[int, int] = (260, 420)):
    """An ipywidgets dropdown of bones and the chosen bone's weights on every mesh, side by side.

    Parameters
    ----------
    meshes : sequence of Mesh
        ``k`` meshes (columns).
    weights : sequence of (n_c, J) sparse matrices or arrays
        ``weights[c]``: every bone's weight at each vertex of ``meshes[c]``;
        the columns are the joints of `names`.
    names : sequence of str
        ``J`` joint names (the columns of every weight matrix).
    titles : sequence of str, optional, keyword-only
        One per column.
    options : sequence of str, optional, keyword-only
        The bones offered (default all of `names`).
    bone : str, optional, keyword-only
        Shown first (default the first option).
    cmap : str, keyword-only
    panel_size : (w, h), keyword-only

    Returns
    -------
    ipywidgets.VBox
        Dropdown and image; ``box.show_bone(name)`` renders that bone and
        returns the PNG bytes.
    """
    import ipywidgets as widgets

    what = "weights_browser"
    k = len(meshes)
    if k == 0:
        raise WorkbenchError(f"{what}: no meshes")
    _check_count(weights, k, what, "weight matrices")
    _check_count(titles, k, what, "titles")
    names = [str(s) for s in names]
    for c, (m, W) in enumerate(zip(meshes, weights)):
        if tuple(np.shape(W)) != (m.n_vertices, len(names)):
            raise WorkbenchError(f"{what}: weights[{c}]: expected shape ({m.n_vertices}, {len(names)}), "
                                 f"got {tuple(np.shape(W))}")
    import scipy.sparse as sp
    mats = [sp.csc_matrix(W) if sp.issparse(W) else np.asarray(W, dtype=np.float64) for W in weights]
    opts = list(options) if options is not None else list(names)
    unknown = [o for o in opts if o not in names]
    if unknown or not opts:
        raise WorkbenchError(f"{what}: unknown bone(s) {unknown[:3]}" if unknown else f"{what}: no bones to offer")
    first = bone if bone is not None else opts[0]
    if first not in names:
        raise WorkbenchError(f"{what}: unknown bone {first!r}")
    size = (panel_size[0] * k, panel_size[1])
    p = _plotter(shape=(1, k), window_size=size, off_screen=True)
    j0 = names.index(first)
    for c, m in enumerate(meshes):
        p.subplot(0, c)
        _weight_panel(p, m, _weight_column(mats[c], j0, m.n_vertices, what), cmap,
                      titles[c] if titles else None, bar=(c == k - 1))
    image = widgets.Image(format="png", width=size[0], height=size[1])
    dropdown = widgets.Dropdown(options=opts, value=first, description="bone")

    def show_bone(name: str) -> bytes:
        if name not in names:
            raise WorkbenchError(f"{what}: unknown bone {name!r}")
        j = names.index(name)
        for c, m in enumerate(meshes):
            # a new surface per bone: pyvista 0.49 does not re-map scalars changed in place
            p.subplot(0, c)
            pd = _polydata(m.V, m.F)
            pd.point_data["weight"] = _weight_column(mats[c], j, m.n_vertices, what)
            p.add_mesh(pd, scalars="weight", cmap=cmap, clim=[0.0, 1.0], show_scalar_bar=False, name="weights",
                       reset_camera=False)
        p.render()
        png = _png(p.screenshot(return_img=True))
        image.value = png
        return png

    dropdown.observe(on_main_thread(lambda change: show_bone(change["new"]), coalesce=True), names="value")
    show_bone(first)
    box = widgets.VBox([dropdown, image])
    box.show_bone = show_bone
    return box


def _check_frames(meshes, frames_V, skeletons, frames_joints, what):
    k = len(meshes)
    if k == 0:
        raise WorkbenchError(f"{what}: no meshes")
    _check_count(frames_V, k, what, "posed vertex arrays")
    _check_count(skeletons, k, what, "skeletons")
    _check_count(frames_joints, k, what, "posed joint arrays")
    if (skeletons is None) != (frames_joints is None):
        raise WorkbenchError(f"{what}: give both skeletons and frames_joints, or neither")
    Vs, Js = [], []
    for i, m in enumerate(meshes):
        V = np.asarray(frames_V[i], dtype=np.float64)
        if V.ndim != 3 or V.shape[1:] != (m.n_vertices, 3):
            raise WorkbenchError(f"{what}: frames_V[{i}]: expected (frames, {m.n_vertices}, 3), got {V.shape}")
        Vs.append(V)
        if frames_joints is not None:
            J = np.asarray(frames_joints[i], dtype=np.float64)
            if J.shape != (len(V), skeletons[i].n_joints, 3):
                raise WorkbenchError(f"{what}: frames_joints[{i}]: expected ({len(V)}, {skeletons[i].n_joints}, 3), "
                                     f"got {J.shape}")
            Js.append(J)
    n_frames = {len(V) for V in Vs}
    if len(n_frames) != 1:
        raise WorkbenchError(f"{what}: every character needs the same number of frames, got "
                             f"{[len(V) for V in Vs]}")
    return Vs, (Js if frames_joints is not None else None), n_frames.pop()


def poses_side_by_side(meshes: Sequence[Mesh], frames_V: Sequence[np.ndarray], *,
                       skeletons: Sequence[Skeleton] | None = None, frames_joints: Sequence[np.ndarray] | None = None,
                       titles: Sequence[str] | None = None, labels: Sequence[str] | None = None,
                       opacity: float = 1.0, share_frame: bool = True,
                       panel_size: tuple[int, int] = (300, 420)):
    """Several characters posed at the same frames: a row per character, a column per frame.

    Parameters
    ----------
    meshes : sequence of Mesh
        ``k`` characters' meshes (their faces are used).
    frames_V : sequence of (f, n_i, 3) float arrays
        ``frames_V[i]``: posed vertices of ``meshes[i]`` at the ``f`` frames
        shown (e.g. ``pose_mesh(character, frames=[...])``); same ``f`` for all.
    skeletons : sequence of Skeleton, optional, keyword-only
    frames_joints : sequence of (f, J_i, 3) float arrays, optional, keyword-only
        Posed joints (e.g. ``joint_positions(skeleton, motion.frames([...]))``),
        drawn over the meshes (lower `opacity` to see them).
    titles : sequence of str, optional, keyword-only
        One per character (row).
    labels : sequence of str, optional, keyword-only
        One per frame (column); default ``frame 0``, ``frame 1`` ...
    opacity : float, keyword-only
    share_frame : bool, keyword-only
        One camera for every panel (sizes and distances walked compare);
        else one per row (each character fills its row). Either way a row's
        camera frames all its frames, so the motion shows.
    panel_size : (w, h), keyword-only

    Returns
    -------
    pyvista.Plotter
        Shape ``(k, f)``; every panel's actors are ``mesh`` (and ``bones``, ``joints``).
    """
    what = "poses_side_by_side"
    Vs, Js, f = _check_frames(meshes, frames_V, skeletons, frames_joints, what)
    k = len(meshes)
    _check_count(titles, k, what, "titles")
    _check_count(labels, f, what, "labels")
    if not 0 <= opacity <= 1:
        raise WorkbenchError(f"{what}: opacity must be in [0, 1], got {opacity}")
    everything = _bounds_of(Vs + (Js or []))
    p = _plotter(shape=(k, f), window_size=(panel_size[0] * f, panel_size[1] * k))
    for i, m in enumerate(meshes):
        row = everything if share_frame else _bounds_of([Vs[i]] + ([Js[i]] if Js else []))
        for c in range(f):
            p.subplot(i, c)
            label = labels[c] if labels is not None else f"frame {c}"
            mesh_plotter(m, V=Vs[i][c], skeleton=skeletons[i] if skeletons is not None else None,
                         joints=Js[i][c] if Js is not None else None, plotter=p, opacity=opacity, bounds=row)
            _panel_title(p, f"{titles[i] if titles else ''} {label}".strip())
    return p


def motion_player_side_by_side(meshes: Sequence[Mesh], frames_V: Sequence[np.ndarray], *,
                               skeletons: Sequence[Skeleton] | None = None,
                               frames_joints: Sequence[np.ndarray] | None = None,
                               titles: Sequence[str] | None = None, opacity: float = 1.0, share_frame: bool = True,
                               fps: float = 30.0, panel_size: tuple[int, int] = (360, 480)):
    """An ipywidgets player (Play + slider) of several characters moving together, side by side.

    Parameters
    ----------
    meshes : sequence of Mesh
        ``k`` characters' meshes.
    frames_V : sequence of (f, n_i, 3) float arrays
        Posed vertices of each character (e.g. :func:`workbench.pose_mesh`), same ``f``.
    skeletons : sequence of Skeleton, optional, keyword-only
    frames_joints : sequence of (f, J_i, 3) float arrays, optional, keyword-only
        Posed joints, drawn when given (with `skeletons`).
    titles : sequence of str, optional, keyword-only
    opacity : float, keyword-only
        Of the meshes.
    share_frame : bool, keyword-only
        One camera for all panels (framing every frame of every character),
        else one per character; fixed over the frames either way, so motion shows.
    fps : float, keyword-only
        Playback rate.
    panel_size : (w, h), keyword-only

    Returns
    -------
    ipywidgets.VBox
        ``box.show_frame(i)`` renders frame ``i`` of every character and
        returns the PNG bytes.
    """
    import ipywidgets as widgets

    what = "motion_player_side_by_side"
    Vs, Js, f = _check_frames(meshes, frames_V, skeletons, frames_joints, what)
    k = len(meshes)
    _check_count(titles, k, what, "titles")
    if not (np.isfinite(fps) and fps > 0):
        raise WorkbenchError(f"{what}: fps must be a positive number, got {fps!r}")
    size = (panel_size[0] * k, panel_size[1])
    everything = _bounds_of(Vs + (Js or []))
    p = _plotter(shape=(1, k), window_size=size, off_screen=True)
    datasets = []
    for i, m in enumerate(meshes):
        p.subplot(0, i)
        own = everything if share_frame else _bounds_of([Vs[i]] + ([Js[i]] if Js else []))
        mesh_plotter(m, V=Vs[i][0], skeleton=skeletons[i] if skeletons is not None else None,
                     joints=Js[i][0] if Js is not None else None, plotter=p, opacity=opacity, bounds=own)
        if titles:
            _panel_title(p, titles[i], font_size=11)
        acts = p.renderers[p.renderers.active_index].actors
        datasets.append((acts["mesh"].mapper.dataset,
                         acts["bones"].mapper.dataset if "bones" in acts else None,
                         acts["joints"].mapper.dataset if "joints" in acts else None))
    image = widgets.Image(format="png", width=size[0], height=size[1])
    play = widgets.Play(min=0, max=f - 1, step=1, interval=int(1000 / fps), description="play")
    slider = widgets.IntSlider(min=0, max=f - 1, description="frame")
    widgets.jslink((play, "value"), (slider, "value"))

    def show_frame(t: int) -> bytes:
        t = int(t)
        if not 0 <= t < f:
            raise WorkbenchError(f"{what}: frame {t} outside 0..{f - 1}")
        for i, (surface, bones, dots) in enumerate(datasets):
            surface.points = Vs[i][t]
            if "Normals" in surface.point_data:          # smooth shading: keep the lighting right
                surface.compute_normals(cell_normals=False, split_vertices=False, inplace=True)
            if bones is not None:
                bones.points = Js[i][t]
                dots.points = Js[i][t]
        _keep_in_depth_range(p)
        p.render()
        png = _png(p.screenshot(return_img=True))
        image.value = png
        return png

    slider.observe(on_main_thread(lambda change: show_frame(change["new"]), coalesce=True), names="value")
    show_frame(0)
    box = widgets.VBox([widgets.HBox([play, slider]), image])
    box.show_frame = show_frame
    return box


# ------------------------------------------------------------------ mixed rows (thesis figures)
def panels_side_by_side(panels: Sequence[dict], *, share_frame: bool = True,
                        panel_size: tuple[int, int] = (420, 640)):
    """One row of panels of different kinds: a mesh, overlaid meshes, a heat map.

    The thesis' figures put a source, its target, the two overlaid and an
    error map in one picture; the other views draw one kind per row.

    Parameters
    ----------
    panels : sequence of dict
        One per panel, with keys

        - ``meshes``: a Mesh, or a sequence of meshes (several are overlaid,
          :func:`overlay_plotter`, in :data:`OVERLAY_COLORS` order);
        - ``values`` (optional): ``(n,)`` floats on the (single) mesh, drawn as a
          heat map (:func:`scalar_plotter`; computed elsewhere), with optional
          ``clim``, ``cmap`` and ``scalar_bar_title``;
        - ``labels`` (optional): the overlaid meshes' names, in their colours;
        - ``opacity`` (optional): of the meshes of a mesh or overlay panel (default 1, overlays
          0.6; a heat map is opaque);
        - ``title`` (optional).
    share_frame : bool, keyword-only
        One camera framing every panel's meshes (sizes and positions compare);
        else each panel frames its own.
    panel_size : (w, h), keyword-only
        Pixels per panel.

    Returns
    -------
    pyvista.Plotter
        Shape ``(1, len(panels))``.
    """
    what = "panels_side_by_side"
    n = len(panels)
    if n == 0:
        raise WorkbenchError(f"{what}: no panels")
    norm = []
    for i, panel in enumerate(panels):
        if not isinstance(panel, dict) or "meshes" not in panel:
            raise WorkbenchError(f"{what}: panel {i} must be a dict with 'meshes'")
        unknown = set(panel) - {"meshes", "values", "labels", "opacity", "title", "clim", "cmap", "scalar_bar_title"}
        if unknown:
            raise WorkbenchError(f"{what}: panel {i}: unknown key(s) {sorted(unknown)}")
        meshes = [panel["meshes"]] if isinstance(panel["meshes"], Mesh) else list(panel["meshes"])
        if not meshes or not all(isinstance(m, Mesh) for m in meshes):
            raise WorkbenchError(f"{what}: panel {i}: 'meshes' must be a Mesh or a non-empty sequence of meshes")
        values = panel.get("values")
        if values is not None:
            if len(meshes) != 1:
                raise WorkbenchError(f"{what}: panel {i}: values need exactly one mesh, got {len(meshes)}")
            values = _check_values(meshes[0], values, f"{what}: panel {i}")
        norm.append((meshes, values, panel))
    shared = _union_bounds([m for ms, _, _ in norm for m in ms]) if share_frame else None
    p = _plotter(shape=(1, n), window_size=(panel_size[0] * n, panel_size[1]))
    for i, (meshes, values, panel) in enumerate(norm):
        p.subplot(0, i)
        bounds = shared if shared is not None else _union_bounds(meshes)
        if values is not None:
            scalar_plotter(meshes[0], values, clim=panel.get("clim"), cmap=panel.get("cmap", "YlOrRd"),
                           scalar_bar_title=panel.get("scalar_bar_title", "value"), plotter=p, bounds=bounds)
        elif len(meshes) > 1:
            overlay_plotter(meshes, labels=panel.get("labels"), opacity=panel.get("opacity", 0.6), plotter=p,
                            bounds=bounds)
        else:
            mesh_plotter(meshes[0], opacity=panel.get("opacity", 1.0), plotter=p, bounds=bounds)
        if panel.get("title"):
            _panel_title(p, str(panel["title"]), font_size=11)
    return p


__all__ += ["panels_side_by_side"]


class EnergyMonitor:
    """The live energy history of :func:`energy_monitor`: ``.history`` (stage -> energies), ``.widget``."""

    def __init__(self, widget, width: int, height: int):
        self.widget = widget
        self.history: dict = {}
        self._size = (width, height)

    def __call__(self, stage: str, iteration: int, total: int, energy: float) -> None:
        self.history.setdefault(stage, []).append(energy)
        self.widget.value = self.png()

    def png(self) -> bytes:
        """The current plot as PNG bytes: energy per outer iteration, one panel per stage, log scale."""
        import matplotlib
        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure

        w, h = self._size
        fig = Figure(figsize=(w / 100, h / 100), dpi=100)
        stages = list(self.history) or ["waiting"]
        for k, stage in enumerate(stages):
            ax = fig.add_subplot(1, len(stages), k + 1)
            e = np.asarray(self.history.get(stage, []), dtype=np.float64)
            if len(e):
                ax.semilogy(np.arange(len(e)), np.maximum(e, 1e-300), "o-", ms=3)
                ax.set_title(f"{stage}: {len(e)} iterations, E = {e[-1]:.4g}", fontsize=9)
            ax.set_xlabel("outer iteration", fontsize=8)
            ax.tick_params(labelsize=7)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()


@contextlib.contextmanager
def energy_monitor(*, width: int = 640, height: int = 240, display: bool = True):
    """Draw the energy of every outer iteration of fairing and fitting while they run (``with`` block).

    Subscribes to :mod:`workbench.progress` for the block; each report redraws
    a small log-scale plot into an ipywidgets Image shown in the cell. Stages
    that come from the cache report nothing.

    Yields
    ------
    EnergyMonitor
        ``.history`` maps a stage's name to its energies (a list of float), ``.widget`` the image.

    Examples
    --------
    >>> from workbench import progress
    >>> with energy_monitor(display=False) as m:
    ...     progress.report("fitting", 0, 5, 2.0)
    >>> m.history
    {'fitting': [2.0]}
    """
    import ipywidgets as widgets

    from .. import progress

    monitor = EnergyMonitor(widgets.Image(format="png", width=width, height=height), width, height)
    monitor.widget.value = monitor.png()
    if display:
        from IPython.display import display as show
        show(monitor.widget)
    with progress.listen(monitor):      # the stages run in the cell's thread: update the widget directly
        yield monitor
