#!/usr/bin/env bash
# Fetch, on a machine with network, what bench/gpu_check.sh installs on a GPU machine without one:
#   .whl/  wheels of the packages such a machine may lack (Python 3.12, x86_64; ~14 MB)
#   .gl/   the GL vendor-neutral loaders (libEGL, libGL, libglvnd) for NVIDIA's EGL (~0.4 MB)
# Both are kept out of git (.gitignore). Versions: those this project is tested with.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON_VERSION:-3.12}
mkdir -p .whl .gl
python -m pip download -q --no-deps --only-binary=:all: --python-version "$PY" --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform manylinux1_x86_64 -d .whl \
    hydra-core==1.3.8 omegaconf==2.3.1 kornia==0.9.2 kornia_rs==0.2.0 trimesh==5.2.5 pyrender==0.1.45 \
    pyglet==2.1.19 freetype-py==2.5.1
# pure-Python packages published as source only
python -m pip wheel -q --no-deps -w .whl antlr4-python3-runtime==4.9.3 PyOpenGL==3.1.0
lists=$(mktemp -d)
mkdir -p "$lists/partial"
apt_opts=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 "-oDir::State::Lists=$lists")
apt-get "${apt_opts[@]}" update -qq
(cd .gl && apt-get "${apt_opts[@]}" download libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
du -sh .whl .gl
