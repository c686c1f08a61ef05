#!/usr/bin/env bash
# Issue 11's GPU check, prepared for a session that is lent a GPU machine (device tool):
# one short script, ~6-8 min. It measures on the GPU
#   1. the paper-size SAC update (batch 128, 6 x 112 x 112 crops), fp32 and bf16, with the
#      peak GPU memory (benchmarks/update_speed.py);
#   2. the async loop of `full` at the paper preset (128 px cameras, the paper's widths),
#      on the fake env: env steps/s, realised updates per step, the latent-model phase's
#      updates and seconds, the learner's peak GPU memory (time/gpu_peak_gib).
# Lift at 128 px is not part of it: robosuite (~0.5 GB installed) cannot travel to the
# device machine, whose image has torch but no MuJoCo / robosuite.
# The device machine's image has torch, numpy, h5py, yaml, tqdm, tensorboard, msgpack,
# matplotlib (no imageio-ffmpeg: no eval videos); gymnasium travels as wheels. Once, here:
#   echo /.whl/ >> .git/info/exclude
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 \
#     --implementation cp --platform manylinux2014_x86_64 -d .whl \
#     gymnasium==1.4.0 Farama-Notifications==0.0.6
# Then with the device tool: run(command="bash benchmarks/gpu_check.sh", carry=[".whl"],
# timeout_s=540). Results land in $OUT (the tool brings them back).
# Here (no GPU) it runs the same steps on the CPU with SMALL=1 (a smoke test of the script).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_check}
STEPS=${STEPS:-1500}
PY=${PY:-python3}
mkdir -p "$OUT"
if compgen -G ".whl/*.whl" > /dev/null; then
  $PY -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/site .whl/*.whl || exit 1
  export PYTHONPATH=/tmp/site:$PWD
else
  export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
fi
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt" 2>&1
$PY -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())" \
  | tee -a "$OUT/gpu.txt"
repeats=20 presets=paper
[ "${SMALL:-0}" = 1 ] && repeats=2 presets=debug STEPS=${STEPS_SMALL:-60}
timeout 240 $PY benchmarks/update_speed.py --presets "$presets" --repeats "$repeats" \
  --threads 8 --out "$OUT/update_speed" 2>&1 | tee "$OUT/update_speed.log"
preset=$presets
demos=$OUT/fake_demos.hdf5
rm -f "$demos"
size=$($PY -c "from latentnn.config import make_config as m; print(m('$preset').env.image_size)")
$PY -m latentnn.cli collect --task fake --num-demos 5 --image-size "$size" --out "$demos" \
  > "$OUT/collect.log" 2>&1
device=cuda
$PY -c "import torch, sys; sys.exit(not torch.cuda.is_available())" || device=cpu
timeout 300 $PY -m latentnn.cli train --task fake --preset "$preset" --method full \
  --demos "$demos" --steps "$STEPS" --train.mode async --train.device "$device" \
  --train.video-every-evals 0 --run-dir "$OUT/run" --no-progress 2>&1 | tee "$OUT/train.log"
for f in train.csv model.csv eval.csv; do
  [ -f "$OUT/run/$f" ] && cp "$OUT/run/$f" "$OUT/run_$f"
done
rm -rf "$OUT/run" "$demos"  # only flat files come back
ls -la "$OUT"
