"""The notebooks in a real browser: JupyterLab, trame views, landmark picking, the motion player.

What a newcomer does after the README's install: ``jupyter lab``, open a notebook, Run All, then
use the mouse. Here JupyterLab runs on 127.0.0.1 (random port and token, its own settings and
runtime folders, a copy of ``notebooks/``), headless Chromium (Debian's ``chromium``, driven by
Playwright; no browser download) opens it, and:

* ``01_landmarks.ipynb``: after Run All Cells, the picker's server-rendered trame view shows
  source and target side by side; three right-clicks on the source, each followed by one on the
  target (positions found on the rendered image), must make three pairs in the table, draw their
  markers, and the save button must write them to ``picked_landmarks.json``;
* ``07_motion.ipynb``: after Run All Cells, pressing Play must change the player's frame and
  its picture.

Screenshots are written to each test's ``tmp_path`` (printed; run with ``-s`` to see it). Every
wait has a timeout, and the server (and the kernels it started) is stopped in the fixture's
teardown. A missing Playwright or Chromium fails the test with what to install;
``WORKBENCH_SKIP_BROWSER=1`` skips these tests on a machine that cannot have them.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
OPT_OUT = "WORKBENCH_SKIP_BROWSER"
CHROMIUM = os.environ.get("WORKBENCH_CHROMIUM", "/usr/bin/chromium")
JUPYTER = Path(sys.executable).with_name("jupyter")
VIEWPORT = {"width": 1600, "height": 1200}

SERVER_START_TIMEOUT = 90          # seconds: JupyterLab answers /api/status
RUN_ALL_TIMEOUT = 180              # seconds: every cell of a notebook has run (cold stage caches)
UI_TIMEOUT = 60_000                # ms: a page element appears (each Playwright call)
CLICK_TIMEOUT = 30                 # seconds: a click's effect reaches the table / the picture
TOTAL_TIMEOUT = 290                # seconds: every wait of this module ends by then (from the server's start)
_deadline = [float("inf")]


# ------------------------------------------------------------------ preconditions
def _require_browser():
    """Playwright and Chromium, or a failure that says what to install (skip only when opted out)."""
    if os.environ.get(OPT_OUT, "").strip().lower() in ("1", "true", "yes"):
        pytest.skip(f"{OPT_OUT} is set: browser tests opted out on this machine")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.fail("the browser test needs Playwright: .venv/bin/pip install -e '.[dev]' (installs the "
                    f"'playwright' package; no browser download is needed), or set {OPT_OUT}=1 to skip",
                    pytrace=False)
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.fail(f"the browser test needs Chromium at {CHROMIUM}: apt-get install chromium (tools/setup.sh "
                    f"does it), or point WORKBENCH_CHROMIUM at a chromium binary, or set {OPT_OUT}=1 to skip",
                    pytrace=False)
    if not JUPYTER.is_file():
        pytest.fail(f"JupyterLab is not installed beside {sys.executable}: .venv/bin/pip install -e "
                    "'.[dev,notebook]'", pytrace=False)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _write_lab_settings(folder: Path) -> None:
    """JupyterLab user settings: all cells attached to the page, no news or update pop-ups."""
    settings = {
        "@jupyterlab/notebook-extension/tracker.jupyterlab-settings": {"windowingMode": "none"},
        "@jupyterlab/apputils-extension/notification.jupyterlab-settings": {"fetchNews": "false",
                                                                            "checkForUpdates": False},
    }
    for name, value in settings.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(value))


def _processes_with_marker(marker: str) -> list[int]:
    """PIDs of the processes this test started: their environment holds `marker` (Linux /proc)."""
    found = []
    needle = f"WORKBENCH_BROWSER_TEST={marker}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        with contextlib.suppress(OSError):
            if needle in (entry / "environ").read_bytes().split(b"\0"):
                found.append(int(entry.name))
    return found


class Lab:
    """A running JupyterLab: its address, token, and the folder it serves."""

    def __init__(self, root: Path, port: int, token: str, log: Path):
        self.root, self.port, self.token, self.log = root, port, token, log

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}/{path.lstrip('/')}?token={self.token}"

    def api(self, path: str, method: str = "GET", timeout: float = 5.0):
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}/api/{path}", method=method,
                                     headers={"Authorization": f"token {self.token}"})
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            body = resp.read()
        return json.loads(body) if body else None

    def log_tail(self, n: int = 40) -> str:
        with contextlib.suppress(OSError):
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        return ""


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """JupyterLab on 127.0.0.1 serving a copy of notebooks/, stopped (with its kernels) afterwards."""
    _require_browser()
    base = tmp_path_factory.mktemp("jupyterlab")
    root = base / "root"
    shutil.copytree(NOTEBOOKS, root / "notebooks", ignore=shutil.ignore_patterns(".ipynb_checkpoints", "*.json"))
    _write_lab_settings(base / "settings")
    port, token, marker = _free_port(), secrets.token_hex(16), secrets.token_hex(8)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYVISTA_OFF_SCREEN", "JUPYTER_TOKEN", "JPY_SESSION_NAME")}   # a user's JupyterLab
    env.update(WORKBENCH_BROWSER_TEST=marker, JUPYTER_RUNTIME_DIR=str(base / "runtime"),
               JUPYTERLAB_WORKSPACES_DIR=str(base / "workspaces"), MPLBACKEND="Agg")
    cmd = [str(JUPYTER), "lab", "--no-browser", "--ServerApp.ip=127.0.0.1", f"--ServerApp.port={port}",
           "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}",
           f"--LabApp.user_settings_dir={base / 'settings'}", f"--LabApp.workspaces_dir={base / 'workspaces'}",
           "--ServerApp.shutdown_no_activity_timeout=600", "--MappingKernelManager.cull_idle_timeout=0"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-root")                      # CI runs as root
    log = base / "jupyterlab.log"
    logfh = open(log, "wb")
    proc = subprocess.Popen(cmd, stdout=logfh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                            cwd=root, start_new_session=True)
    server = Lab(root, port, token, log)
    _deadline[0] = time.monotonic() + TOTAL_TIMEOUT
    try:
        deadline = time.monotonic() + SERVER_START_TIMEOUT
        while True:
            if proc.poll() is not None:
                pytest.fail(f"JupyterLab exited ({proc.returncode}) while starting:\n{server.log_tail()}",
                            pytrace=False)
            with contextlib.suppress(OSError, ValueError):
                if server.api("status", timeout=2) is not None:
                    break
            if time.monotonic() > deadline:
                pytest.fail(f"JupyterLab did not answer within {SERVER_START_TIMEOUT} s:\n{server.log_tail()}",
                            pytrace=False)
            time.sleep(0.5)
        print(f"\nJupyterLab: {server.url('lab')}  (log {log})")
        yield server
    finally:
        with contextlib.suppress(Exception):            # kernels first, through the server
            for k in server.api("kernels"):
                server.api(f"kernels/{k['id']}", method="DELETE", timeout=10)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        for pid in _processes_with_marker(marker):      # kernels run in their own sessions
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        logfh.close()


@pytest.fixture(scope="module")
def browser(lab):
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, timeout=60_000,
                               args=["--no-sandbox", "--disable-dev-shm-usage"])   # root in CI: no sandbox
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(lab, browser, tmp_path):
    context = browser.new_context(viewport=VIEWPORT)
    pg = context.new_page()
    pg.set_default_timeout(UI_TIMEOUT)
    pg.console_messages = []
    pg.on("console", lambda m: pg.console_messages.append(f"{m.type}: {m.text}"))
    print(f"\nscreenshots: {tmp_path}")
    try:
        yield pg
    finally:
        with contextlib.suppress(Exception):
            pg.screenshot(path=str(tmp_path / "last.png"))
        (tmp_path / "console.log").write_text("\n".join(pg.console_messages) + "\n")   # the page's own messages
        context.close()
        with contextlib.suppress(Exception):            # this test's kernels: the next test starts its own
            for k in lab.api("kernels"):
                lab.api(f"kernels/{k['id']}", method="DELETE", timeout=10)


# ------------------------------------------------------------------ driving JupyterLab
def _image(png: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def _wait(what: str, predicate, timeout: float, interval: float = 0.25):
    """Poll `predicate` until it returns something (not None / False), at most `timeout` seconds
    and never past the module's :data:`TOTAL_TIMEOUT`."""
    deadline = min(time.monotonic() + timeout, _deadline[0])
    while True:
        value = predicate()
        if value is not None and value is not False:       # (an image counts as done)
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what} (limit {timeout:g} s; the whole module has "
                                 f"{TOTAL_TIMEOUT} s)")
        time.sleep(interval)


_CELL_STATE_JS = """() => {
  const cells = [...document.querySelectorAll('.jp-Notebook .jp-CodeCell')];
  const prompts = cells.map(c => (c.querySelector('.jp-InputPrompt') || {}).textContent || '');
  const errors = [...document.querySelectorAll('.jp-Notebook .jp-OutputArea-output')]
      .map(o => o.textContent).filter(t => /Traceback \\(most recent call last\\)|^\\s*-{20,}\\s*\\n?\\w*(Error|Exception)/.test(t));
  return {n: cells.length, running: prompts.filter(p => p.includes('*')).length,
          done: prompts.filter(p => /\\[\\d+\\]/.test(p)).length, errors: errors.map(t => t.slice(0, 2000))};
}"""


def _kernel_idle(page) -> bool:
    """The status bar says the notebook's kernel is idle ("Python 3 (ipykernel) | Idle")."""
    return page.locator(".jp-StatusBar-Left", has_text=re.compile(r"\| Idle")).count() > 0


def _kernel_dialog(page) -> bool:
    """Accept JupyterLab's "Select Kernel" dialog (shown when a run starts before the kernel is connected)."""
    dialog = page.locator(".jp-Dialog", has_text="Select Kernel")
    if dialog.count():
        dialog.locator(".jp-mod-accept").click()
    return False


def open_and_run_all(page, lab: Lab, notebook: str, shots: Path) -> None:
    """Open `notebook` in JupyterLab, wait for its kernel, Run > Run All Cells, wait until every cell ran."""
    # a workspace of its own: JupyterLab restores no tab of an earlier test, and Run All goes to this one
    page.goto(lab.url(f"lab/workspaces/{Path(notebook).stem}-{secrets.token_hex(4)}/tree/notebooks/{notebook}"))
    page.wait_for_selector(".jp-Notebook .jp-CodeCell")
    page.locator(".lm-TabBar-tab.jp-mod-current", has_text=notebook).first.wait_for()
    _wait(f"{notebook}: its kernel to be idle", lambda: _kernel_dialog(page) or _kernel_idle(page), UI_TIMEOUT / 1000)
    page.screenshot(path=str(shots / f"{Path(notebook).stem}-opened.png"))
    page.locator(".lm-MenuBar-item", has_text=re.compile(r"^Run$")).click()
    page.locator(".lm-Menu-item", has_text="Run All Cells").first.click()
    t0 = time.monotonic()

    def finished():
        _kernel_dialog(page)
        state = page.evaluate(_CELL_STATE_JS)
        if state["errors"]:
            page.screenshot(path=str(shots / f"{Path(notebook).stem}-error.png"))
            raise AssertionError(f"{notebook}: a cell failed:\n{state['errors'][0]}")
        return state["n"] > 0 and state["running"] == 0 and state["done"] == state["n"]

    _wait(f"{notebook}: every cell to run", finished, RUN_ALL_TIMEOUT, interval=0.5)
    print(f"{notebook}: Run All Cells took {time.monotonic() - t0:.1f} s")


def cell_with(page, code: str, *, last: bool = False):
    """The code cell whose input contains `code` (the last of several with ``last=True``)."""
    cell = page.locator(".jp-Notebook .jp-CodeCell").filter(has=page.locator(".jp-InputArea", has_text=code))
    if last and cell.count() > 1:
        return cell.last
    assert cell.count() == 1, f"expected one cell with {code!r}, found {cell.count()}"
    return cell


# ------------------------------------------------------------------ reading the rendered view
def body_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the skin-coloured meshes (theme colour #d8c3a5, shaded): warm, neither white nor dark."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r - b > 18) & (r > 70) & (r < 250) & (abs(r - g) < 60)


def marker_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the red (pairs) and orange (pending) marker spheres, shaded: redder than the skin.

    The skin's green is ~0.9 of its red in any light; the markers' is below 0.7.
    """
    r, g = img[..., 0], img[..., 1]
    return (r > 50) & (r - g > 25) & (g < 0.75 * r)


def _erode(mask: np.ndarray, k: int) -> np.ndarray:
    out = mask.copy()
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            out &= np.roll(np.roll(mask, dy, axis=0), dx, axis=1)
    return out


def click_targets(img: np.ndarray, n: int, *, top: int = 70) -> list[list[tuple[int, int]]]:
    """`n` (x, y) pixels well inside the mesh in each half of the view (left: source, right: target).

    Taken at spread-out fractions of the mesh's pixels (ordered top to bottom), away from its
    silhouette and below the `top` rows (the view's menu and the picking message).
    """
    h, w, _ = img.shape
    halves = []
    for x0, x1 in ((0, w // 2), (w // 2, w)):
        mask = np.zeros((h, w), bool)
        mask[top:h - 10, x0 + 10:x1 - 10] = True
        mask &= _erode(body_mask(img), 4)
        ys, xs = np.nonzero(mask)
        assert len(ys) > 200, f"no mesh to click on in the {'left' if x0 == 0 else 'right'} half of the view"
        order = np.lexsort((xs, ys))
        halves.append([(int(xs[order[int(q * (len(ys) - 1))]]), int(ys[order[int(q * (len(ys) - 1))]]))
                       for q in np.linspace(0.3, 0.7, n)])
    return halves


def near(mask: np.ndarray, xy: tuple[int, int], radius: int = 14) -> int:
    x, y = xy
    return int(mask[max(0, y - radius):y + radius + 1, max(0, x - radius):x + radius + 1].sum())


# ------------------------------------------------------------------ the backend choice these tests rely on
# (no browser: they run first, before the module's JupyterLab and Chromium start)
@pytest.fixture
def fresh_viz(monkeypatch):
    """viz.configure's module state and pyvista's theme, restored afterwards."""
    import pyvista as pv

    from workbench.viz import views
    trame_theme = (pv.global_theme.trame.server_proxy_enabled, pv.global_theme.trame.server_proxy_prefix)
    had_vtklocal = "trame.widgets.vtklocal" in sys.modules
    yield views
    pv.global_theme.trame.server_proxy_enabled, pv.global_theme.trame.server_proxy_prefix = trame_theme
    if not had_vtklocal and sys.modules.get("trame.widgets.vtklocal", 0) is None:
        del sys.modules["trame.widgets.vtklocal"]
    monkeypatch.setenv("PYVISTA_OFF_SCREEN", "true")
    views.configure()


def test_configure_picks_static_when_headless_and_trame_in_a_kernel(fresh_viz, monkeypatch):
    views = fresh_viz
    monkeypatch.setenv("PYVISTA_OFF_SCREEN", "true")
    monkeypatch.setattr(views, "_in_kernel", lambda: True)
    assert views.choose_backend() == "static"                   # headless by request (tests, CI)
    monkeypatch.delenv("PYVISTA_OFF_SCREEN")
    assert views.choose_backend() == "trame"                    # JupyterLab
    monkeypatch.setattr(views, "_trame_installed", lambda: False)
    assert views.choose_backend() == "static"                   # no trame: pictures
    monkeypatch.setattr(views, "_in_kernel", lambda: False)
    monkeypatch.setattr(views, "_trame_installed", lambda: True)
    assert views.choose_backend() == "static"                   # a plain interpreter
    assert views.configure() == "static" and views.current_backend() == "static"


def test_configure_trame_goes_through_the_server_proxy_when_jupyter_runs_the_kernel(fresh_viz, monkeypatch):
    import pyvista as pv
    views = fresh_viz
    for name in ("PYVISTA_TRAME_SERVER_PROXY_PREFIX", "PYVISTA_TRAME_JUPYTER_MODE", "JUPYTERHUB_SERVICE_PREFIX"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("JPY_SESSION_NAME", "/notebooks/01_landmarks.ipynb")
    pv.global_theme.trame.server_proxy_enabled = False
    assert views.configure(backend="trame") == "trame"
    assert pv.global_theme.jupyter_backend == "trame" and views.current_backend() == "trame"
    assert pv.global_theme.trame.server_proxy_enabled and pv.global_theme.trame.server_proxy_prefix == "/proxy/"
    assert pv.global_theme.window_size == list(views.WINDOW_SIZE)
    with pytest.raises(ImportError):                            # the wasm view (a download) stays out
        from trame.widgets import vtklocal  # noqa: F401
    pv.global_theme.trame.server_proxy_enabled = False
    monkeypatch.setenv("PYVISTA_TRAME_JUPYTER_MODE", "native")  # the user's own setting wins
    views.configure(backend="trame")
    assert not pv.global_theme.trame.server_proxy_enabled


def test_widget_callbacks_render_on_the_main_thread(fresh_viz):
    """A callback called from another thread (a kernel subshell) runs on the main thread's loop."""
    import asyncio
    import threading
    views = fresh_viz
    ran = []
    plain = views.on_main_thread(lambda k: ran.append(("plain", k, threading.current_thread().name)))
    latest = views.on_main_thread(lambda k: ran.append(("latest", k, threading.current_thread().name)),
                                  coalesce=True)

    async def kernel():
        views._remember_main_loop()
        plain("here")                                           # the main thread: at once
        assert ran == [("plain", "here", "MainThread")]

        def subshell():
            for k in range(5):
                plain(k)
                latest(k)
        t = threading.Thread(target=subshell, name="subshell")
        t.start()
        t.join()
        for _ in range(20):
            await asyncio.sleep(0.01)

    try:
        asyncio.run(kernel())
    finally:
        views._main_loop = None
    assert [k for what, k, _ in ran if what == "plain"] == ["here", 0, 1, 2, 3, 4]       # every click, in order
    assert [k for what, k, _ in ran if what == "latest"] == [4]                        # only the latest frame
    assert {name for _, _, name in ran} == {"MainThread"}


# ------------------------------------------------------------------ the browser tests
@pytest.mark.browser
def test_pick_landmarks_with_the_mouse_in_jupyterlab(lab, page, tmp_path):
    t_start = time.monotonic()
    open_and_run_all(page, lab, "01_landmarks.ipynb", tmp_path)
    cell = cell_with(page, "picker.show()")
    view = cell.locator("iframe.pyvista")
    view.wait_for(state="visible")
    view.scroll_into_view_if_needed()
    # the trame page inside the iframe is served through jupyter-server-proxy
    frame = view.element_handle().content_frame()
    assert frame is not None and "/proxy/" in frame.url, f"the view's page is not proxied: {frame and frame.url}"

    def rendered():
        img = _image(view.screenshot())
        h, w, _ = img.shape
        left, right = body_mask(img[:, : w // 2]).sum(), body_mask(img[:, w // 2:]).sum()
        return img if min(left, right) > 500 else None

    img = _wait("the picker's view to show both meshes", rendered, CLICK_TIMEOUT)
    (tmp_path / "01-view.png").write_bytes(view.screenshot())
    box = view.bounding_box()
    sources, targets = click_targets(img, 3)
    print(f"view at {box}; source clicks {sources}, target clicks {targets} (pixels in the view)")

    table = cell.locator(".workbench-picker-table select option")
    counter = cell.locator(".widget-html", has_text="/ 50 pairs")
    status = cell.locator(".widget-html").last
    assert table.count() == 0 and "0 / 50" in counter.inner_text()

    def right_click(xy):
        page.mouse.click(box["x"] + xy[0], box["y"] + xy[1], button="right")

    for k, (s, t) in enumerate(zip(sources, targets)):
        right_click(s)
        _wait(f"pair {k}: the source click to register",
              lambda: "source point picked: now click its match on the target" in status.inner_text(),
              CLICK_TIMEOUT)
        if k == 0:
            # the pending point's marker now sits under the mouse: a click there must go through it to
            # the mesh (markers are not pickable) and replace the pending point, not be lost on the glyph
            _wait("the pending marker under the mouse", lambda: near(marker_mask(_image(view.screenshot())), s) > 10,
                  CLICK_TIMEOUT)
            right_click(s)
            _wait("a click on the pending marker to reach the mesh",
                  lambda: "source point replaced" in status.inner_text(), CLICK_TIMEOUT)
        right_click(t)
        _wait(f"pair {k}: the pair to appear in the table", lambda: table.count() == k + 1, CLICK_TIMEOUT)
        # the table, the counter and the status are separate widgets, each updated by its own message
        _wait(f"pair {k}: the counter to count it", lambda: f"{k + 1} / 50 pairs" in counter.inner_text(),
              CLICK_TIMEOUT)
        _wait(f"pair {k}: the status to report it", lambda: f"pair {k} made" in status.inner_text(), CLICK_TIMEOUT)

    # the markers are drawn on both meshes, where the clicks were (the view pushes a new picture)
    def markers_drawn():
        shot = _image(view.screenshot())
        m = marker_mask(shot)
        return shot if all(near(m, xy) > 10 for xy in sources + targets) else None

    try:
        shot = _wait("the pair markers at the clicked points", markers_drawn, CLICK_TIMEOUT)
    finally:
        (tmp_path / "01-picked.png").write_bytes(view.screenshot())
    cell.screenshot(path=str(tmp_path / "01-picker-cell.png"))
    assert np.abs(shot - img).mean() > 0.05

    rows = [table.nth(i).inner_text().replace("\xa0", " ") for i in range(table.count())]   # (nbsp)
    pattern = re.compile(r"^\s*(\d+)\s+f(\d+)\s*\(([\d.]+) ([\d.]+) ([\d.]+)\)\s+f(\d+)\s*\(([\d.]+) ([\d.]+) ([\d.]+)\)")
    parsed = [pattern.match(r) for r in rows]
    assert all(parsed), rows
    print("table:", *rows, sep="\n  ")

    saved = lab.root / "notebooks" / "picked_landmarks.json"
    assert not saved.exists()
    cell.locator("button", has_text=re.compile(r"^\s*save\s*$")).click()
    _wait("the save button's status line", lambda: "saved 3 pairs" in status.inner_text(), CLICK_TIMEOUT)
    data = json.loads(saved.read_text())
    pairs = data["pairs"]
    assert data["meta"]["made_by"] == "workbench.viz.LandmarkPicker" and len(pairs) == 3
    for m, pair in zip(parsed, pairs):
        assert int(m.group(2)) == pair["source"]["face"] and int(m.group(6)) == pair["target"]["face"]
        assert np.allclose([float(m.group(i)) for i in (3, 4, 5)], pair["source"]["barycentric"], atol=0.006)
        assert np.allclose([float(m.group(i)) for i in (7, 8, 9)], pair["target"]["barycentric"], atol=0.006)
    page.screenshot(path=str(tmp_path / "01-page.png"))
    print(f"01_landmarks: {time.monotonic() - t_start:.1f} s")


@pytest.mark.browser
def test_motion_notebook_plays_frames(lab, page, tmp_path):
    t_start = time.monotonic()
    open_and_run_all(page, lab, "07_motion.ipynb", tmp_path)
    cell = cell_with(page, "motion_player_side_by_side(", last=True)     # the player cell, after the fps one
    picture = cell.locator(".widget-image").first
    picture.wait_for(state="visible")
    picture.scroll_into_view_if_needed()
    readout = cell.locator(".widget-readout").first
    first = _image(picture.screenshot())
    (tmp_path / "07-frame-first.png").write_bytes(picture.screenshot())
    assert body_mask(first).sum() > 1000, "the player shows no character"
    assert readout.inner_text().strip() == "0"

    cell.locator(".widget-play button").first.click()             # Play
    _wait("Play to advance the slider", lambda: readout.inner_text().strip() not in ("", "0"), CLICK_TIMEOUT)

    def changed():
        img = _image(picture.screenshot())
        return img if np.abs(img - first).mean() > 0.2 else None

    later = _wait("the player's picture to change", changed, CLICK_TIMEOUT)
    (tmp_path / "07-frame-later.png").write_bytes(picture.screenshot())
    time.sleep(1.0)                                               # a few more frames
    for name in ("later", "latest"):
        shot = _image(picture.screenshot())
        (tmp_path / f"07-frame-{name}.png").write_bytes(picture.screenshot())
        # the characters are still there, in their colours: no black frame (a frame rendered by a widget
        # callback on a kernel subshell thread, away from the render window's GL context, comes out black)
        assert body_mask(shot).sum() > 0.3 * body_mask(first).sum(), f"frame {name}: no character in the picture"
        assert (shot > 240).all(axis=-1).mean() > 0.5, f"frame {name}: the white background is gone"
        time.sleep(0.5)
    frame = int(readout.inner_text())
    cell.locator(".widget-play button").nth(1).click()            # Stop (back to frame 0)
    print(f"07_motion: frame {frame} after Play; mean pixel change {np.abs(later - first).mean():.2f}; "
          f"{time.monotonic() - t_start:.1f} s")
    page.screenshot(path=str(tmp_path / "07-page.png"))
