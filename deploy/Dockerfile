# The grasp dataset factory on the CPU: pyrender renders depth through OSMesa (Mesa's software rasteriser).
# Build from the repository root, where Docker runs (deploy/README.md, "The image"):
#   docker build --platform linux/amd64 -f deploy/Dockerfile -t grasp-factory:cpu .
# Check it with the smoke job, a merge and an audit:
#   docker run --rm grasp-factory:cpu bash /opt/grasp-factory/deploy/smoke.sh
# The same image serves as a Ray head or worker (KubeRay, `ray start`) and as a plain `factory` command.
FROM python:3.11-slim-bookworm

# PATH: the virtual environment first. Login shells (KubeRay starts Ray with `bash -lc`) reset PATH in
# /etc/profile, so /etc/profile.d/ puts it back below. PYOPENGL_PLATFORM: a spec's `render.backend: auto` follows it.
ENV PATH=/opt/venv/bin:$PATH \
    VIRTUAL_ENV=/opt/venv \
    PYOPENGL_PLATFORM=osmesa \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# The system libraries of scripts/setup.sh (tests/test_deploy.py checks that the lists agree), and wget for KubeRay's
# health probes. Debian's versions are not pinned: the base image's release fixes them, and old point releases leave
# the mirror, so a pin would break the build rather than make it reproducible.
# hadolint ignore=DL3008,SC2016
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      libosmesa6 libegl1 libegl-mesa0 libgbm1 libgl1-mesa-dri libgl1 libglu1-mesa \
      wget \
 && rm -rf /var/lib/apt/lists/* \
 && echo 'export PATH=/opt/venv/bin:$PATH' > /etc/profile.d/grasp-factory.sh \
 && useradd --create-home --uid 1000 --shell /bin/bash factory

WORKDIR /opt/grasp-factory

# Dependencies first, from the locks alone, so that a change of the source does not reinstall them; as in
# scripts/setup.sh, every file must match the lock's sha256: pip itself and pyrender (without its dependencies:
# shared/reference/dependency-notes.md, "pyrender trap") from requirements-nodeps.lock, then the runtime lock (no
# test or lint tools). --no-deps: the lock is complete. torch: the lock holds
# torch==2.13.0+cpu, which PyTorch's CPU index serves (PyPI has only the CUDA build, of several GB). The lock's
# hashes are those of the x86_64 Linux wheels: the image is linux/amd64.
COPY requirements.lock requirements-nodeps.lock ./
RUN python -m venv /opt/venv \
 && pip install --require-hashes --no-deps -r requirements-nodeps.lock \
 && pip install --require-hashes --no-deps --extra-index-url https://download.pytorch.org/whl/cpu -r requirements.lock

# The project itself, editable as scripts/setup.sh installs it: the built-in specs (`factory run dexnet2`) are read
# from jobs/ beside the package.
COPY . .
RUN pip install --no-deps -e .

# The numeric id, so that Kubernetes' runAsNonRoot can verify it without reading /etc/passwd.
USER 1000:1000
WORKDIR /home/factory
CMD ["factory", "--help"]
