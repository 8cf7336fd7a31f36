#!/usr/bin/env bash
# On a machine with one NVIDIA GPU and no network (its own torch, lightning, torchmetrics, opencv,
# scipy, matplotlib): install what is missing from .whl/ (bench/fetch_gpu_wheels.sh), then, in
# under 5 minutes, run the tests marked gpu, `rnnpose.bench modules` and `train` on CUDA for both
# configs, and a 2-minute training of rnnpose_small with its evaluation table. Output: $OUT (or
# gpu_check/), one log per part; the BENCH lines are the figures.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-gpu_check}
mkdir -p "$OUT"
SITE=/tmp/rnnpose_site

# 1. what the machine lacks: the GL loaders for NVIDIA's EGL, the wheels, the project itself
if [ -d .gl ] && ! ldconfig -p | grep -q libEGL.so.1; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
for icd in /usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json /usr/share/glvnd/egl_vendor.d/10_nvidia.json; do
    [ -f "$icd" ] && export __EGL_VENDOR_LIBRARY_FILENAMES="$icd" && break
done
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" .whl/*.whl \
    || { echo "wheel install failed: run bench/fetch_gpu_wheels.sh where there is network"; exit 1; }
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target "$SITE" . \
    || { echo "project install failed"; exit 1; }
export PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}" PYOPENGL_PLATFORM=egl WANDB_MODE=disabled PYTHONUNBUFFERED=1
python3 -c "import torch, rnnpose.refiner; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), \
torch.cuda.get_device_name(0) if torch.cuda.is_available() else '')" | tee "$OUT/env.log"

# 2. the tests marked gpu (renderer on the NVIDIA EGL device, a training step, the oracle on CUDA)
timeout 120 python3 -m pytest -m gpu -q -p no:cacheprovider tests/test_gpu.py 2>&1 | tee "$OUT/tests.log"

# 3. the benchmarks on CUDA
for config in rnnpose rnnpose_small; do
    timeout 60 python3 -m rnnpose.bench modules --device cuda --config "$config" --batches 1 16 2>&1 | tee "$OUT/modules_$config.log"
done
timeout 60 python3 -m rnnpose.bench train --device cuda --config rnnpose rnnpose_small --batch 8 2>&1 | tee "$OUT/train.log"

# 4. a 2-minute training of rnnpose_small and its evaluation table
timeout 200 python3 -m rnnpose.train +experiment=quickstart trainer=gpu trainer.max_time=00:00:02:00 \
    data.num_workers=4 logger=csv hydra.run.dir="$OUT/train_run" 2>&1 | tail -40 | tee "$OUT/training.log"
grep -h "^BENCH" "$OUT"/*.log > "$OUT/figures.jsonl" || true
echo "figures: $OUT/figures.jsonl"
