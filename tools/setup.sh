#!/usr/bin/env bash
# Set up everything the workbench needs on a fresh machine, idempotently:
#   - Debian packages: libassimp5 (assimp, read by pyassimp in the tests),
#     libsuitesparse-dev (CHOLMOD, built into scikit-sparse for the solvers),
#     OpenGL/EGL/OSMesa libraries for pyvista's off-screen rendering (also what the
#     trame server renders JupyterLab's views with), chromium for the browser test
#     (tests/test_browser.py drives it with Playwright; Playwright downloads no browser);
#   - a virtual environment in .venv with the package (editable) and its extras
#     (dev: pytest, playwright...; notebook: JupyterLab, pyvista's trame backend).
# Re-running it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
APT_PACKAGES="libassimp5 libgl1 libegl1 libosmesa6 libxrender1 libsuitesparse-dev chromium"

missing=""
for pkg in $APT_PACKAGES; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing="$missing $pkg"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO="sudo"; else SUDO="none"; fi
  if [ "$SUDO" = none ]; then
    echo "setup: please install these Debian packages:$missing" >&2
  else
    echo "setup: installing Debian packages:$missing"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.workbench-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing the workbench and its extras into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[dev,notebook]'
  touch "$stamp"
fi
