#!/usr/bin/env bash
# Sets up a fresh machine for the grasp dataset factory: system packages, a virtual environment in
# .venv, the project (editable) and its dependencies, including the two traps of
# dependency-notes.md (pyrender's PyOpenGL pin; torch==2.13.0, the CPU build).
#
# Every dependency comes from a lock of exact versions and sha256 hashes: requirements.lock is what runs the
# factory (the base install and the extras pybullet, objectstore and render: the images and the cluster nodes
# install it, `--runtime`); requirements-dev.lock adds the dev extra (tests, linters, moto, Hugging Face datasets)
# at the same versions, and is what this script installs by default (`make test`). requirements-nodeps.lock pins
# pip itself and pyrender, which is installed without its dependencies (the PyOpenGL trap). requirements-gpu.lock
# is the GPU image's torch: the same version built with CUDA, the CUDA wheels it brings, and the packages it shares
# with the runtime lock at the runtime lock's versions. So a workstation, the image and every node of a cluster get
# the same Ray and the same libraries. The wheels are CPython 3.11 on x86-64 Linux. `bash scripts/setup.sh --lock`
# regenerates the locks from pyproject.toml (pip-tools, in a throw-away environment) against the configured package
# index, keeping every version already locked that still fits (the GPU lock against GPU_TORCH_INDEX, default PyPI,
# whose Linux torch is the CUDA 13.0 build): run it after editing the dependencies, and commit the result.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
RUNTIME_LOCK=requirements.lock
DEV_LOCK=requirements-dev.lock
NODEPS_LOCK=requirements-nodeps.lock
GPU_LOCK=requirements-gpu.lock
GPU_TORCH_INDEX=${GPU_TORCH_INDEX:-https://pypi.org/simple}
LOCK=$DEV_LOCK
PIP_TOOLS="pip-tools==7.7.0"
RUNTIME_EXTRAS=(--extra pybullet --extra objectstore --extra render)

if [ "${1:-}" = "--lock" ]; then
  tools=$(mktemp -d)
  trap 'rm -rf "$tools"' EXIT
  "$PYTHON" -m venv "$tools"
  "$tools/bin/python" -m pip --disable-pip-version-check -q install "$PIP_TOOLS"
  # --strip-extras: every package on a line of its own; --allow-unsafe: setuptools (a dependency of some) is locked
  # too. pip-compile keeps the versions its output file already holds: the dev lock starts from the runtime one,
  # and the runtime one is then compiled from the dev lock's versions, so the two agree on every shared package.
  compile=("$tools/bin/pip-compile" --quiet --generate-hashes --strip-extras --allow-unsafe --no-emit-index-url
    --no-emit-find-links)
  [ -f "$DEV_LOCK" ] || cp "$RUNTIME_LOCK" "$DEV_LOCK"
  CUSTOM_COMPILE_COMMAND="bash scripts/setup.sh --lock" "${compile[@]}" --all-extras -o "$DEV_LOCK" pyproject.toml
  cp "$DEV_LOCK" "$RUNTIME_LOCK"
  CUSTOM_COMPILE_COMMAND="bash scripts/setup.sh --lock" "${compile[@]}" "${RUNTIME_EXTRAS[@]}" -o "$RUNTIME_LOCK" \
    pyproject.toml
  # The GPU lock: the runtime lock's torch version from GPU_TORCH_INDEX, held to the runtime lock's versions. Without
  # this machine's pip configuration, whose local index may hold the CPU build under the same version. In the tools
  # folder, so that the lock names its input by a relative path.
  torch_version=$(sed -n 's/^torch==\([0-9.]*\)+cpu .*/\1/p' "$RUNTIME_LOCK")
  awk '/^[A-Za-z0-9_.-]+==/ && !/^torch==/ {print $1}' "$RUNTIME_LOCK" > "$tools/runtime-versions.txt"
  printf 'torch==%s\n-c runtime-versions.txt\n' "$torch_version" > "$tools/gpu.in"
  [ ! -f "$GPU_LOCK" ] || cp "$GPU_LOCK" "$tools/gpu.lock"
  (cd "$tools" && PIP_CONFIG_FILE=/dev/null PIP_FIND_LINKS='' CUSTOM_COMPILE_COMMAND="bash scripts/setup.sh --lock" \
    "${compile[@]}" --index-url "$GPU_TORCH_INDEX" -o gpu.lock gpu.in)
  cp "$tools/gpu.lock" "$GPU_LOCK"
  echo "setup: wrote $RUNTIME_LOCK, $DEV_LOCK and $GPU_LOCK"
  exit 0
fi
if [ "${1:-}" = "--runtime" ]; then
  LOCK=$RUNTIME_LOCK  # a node or an image: no test or lint tools
fi

need_apt=()
# libosmesa6: pyrender's CPU off-screen renderer; libegl1, libegl-mesa0, libgbm1, libgl1-mesa-dri: the EGL path
# (Mesa llvmpipe without a GPU, the vendor driver where one exists).
system=(libosmesa6 libegl1 libegl-mesa0 libgbm1 libgl1-mesa-dri libgl1 libglu1-mesa)
# chromium: the headless browser tests/test_browse.py drives (through playwright, from the dev lock) to check the page
# `factory browse` writes; a node or an image does not need it.
[ "$LOCK" = "$RUNTIME_LOCK" ] || system+=(chromium)
for pkg in "${system[@]}"; do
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
echo "setup: installing pip and pyrender ($NODEPS_LOCK), the dependencies ($LOCK), then the project"
# --require-hashes: a package missing from the lock, or a file other than the locked one, is an error rather than
# a silent download. pyrender without its dependencies (they are in the lock: the render extra).
"${PIP[@]}" install --require-hashes --no-deps -r "$NODEPS_LOCK"
"${PIP[@]}" install --require-hashes -r "$LOCK"
"${PIP[@]}" install --no-deps -e .
touch "$VENV/.installed"
echo "setup: done ($VENV)"
