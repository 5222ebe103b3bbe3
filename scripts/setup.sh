#!/usr/bin/env bash
# Sets up a fresh machine for the grasp dataset factory: system packages, a virtual environment in
# .venv, the project (editable) and its dependencies, including the two traps of
# dependency-notes.md (pyrender's PyOpenGL pin; torch==2.13.0, the CPU build).
#
# Every dependency comes from requirements.lock (exact versions and sha256 hashes of the base install and all
# extras), so a workstation, the image and every node of a cluster get the same Ray and the same libraries.
# `bash scripts/setup.sh --lock` regenerates it from pyproject.toml (pip-tools, in a throw-away environment) against
# the configured package index: run it after editing the dependencies, and commit the result.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
LOCK=requirements.lock
PIP_TOOLS="pip-tools==7.7.0"

if [ "${1:-}" = "--lock" ]; then
  tools=$(mktemp -d)
  trap 'rm -rf "$tools"' EXIT
  "$PYTHON" -m venv "$tools"
  "$tools/bin/python" -m pip --disable-pip-version-check -q install "$PIP_TOOLS"
  # --strip-extras: every package on a line of its own; --allow-unsafe: setuptools (a dependency of some) is locked too.
  CUSTOM_COMPILE_COMMAND="bash scripts/setup.sh --lock" "$tools/bin/pip-compile" --quiet --all-extras \
    --generate-hashes --strip-extras --allow-unsafe --no-emit-index-url --no-emit-find-links -o "$LOCK" pyproject.toml
  echo "setup: wrote $LOCK"
  exit 0
fi

need_apt=()
# libosmesa6: pyrender's CPU off-screen renderer; libegl1, libegl-mesa0, libgbm1, libgl1-mesa-dri: the EGL path
# (Mesa llvmpipe without a GPU, the vendor driver where one exists).
for pkg in libosmesa6 libegl1 libegl-mesa0 libgbm1 libgl1-mesa-dri libgl1 libglu1-mesa; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${need_apt[*]}"
  if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV with $($PYTHON --version)"
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check -q)
"${PIP[@]}" install --upgrade "pip>=24"
echo "setup: installing the dependencies from $LOCK, then the project"
# All extras (dev, pybullet: the tests read its real random_urdfs; objectstore; render: the PyOpenGL that works
# with OSMesa and EGL). --require-hashes: a package missing from the lock, or a file other than the locked one,
# is an error rather than a silent download.
"${PIP[@]}" install --require-hashes -r "$LOCK"
"${PIP[@]}" install --no-deps -e .
# pyrender last, without its dependencies (they are in the lock: the render extra).
"${PIP[@]}" install --no-deps "pyrender==0.1.45"
touch "$VENV/.installed"
echo "setup: done ($VENV)"
