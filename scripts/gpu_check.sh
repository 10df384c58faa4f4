#!/usr/bin/env bash
# The GPU check: at most 8 minutes on a machine with one CUDA GPU. Never part of CI (CI has no GPU).
#
#   scripts/gpu_check.sh [OUT]          # OUT: where the logs, JSON and figure go (default runs/gpu_check;
#                                       # on a lent device machine: "$OUT")
#
# 1. the CUDA tests (test/test_learner.py -k cuda: a CUDA learner trains, its checkpoint loads on the CPU);
# 2. update throughput at the paper's preset on the GPU (bench/update_throughput.py --device cuda), against
#    the paper's Table 7 (SSPG at UTD 10: 50.9 s of training per 1000 env steps, i.e. ~196 updates/s
#    counting the whole step as updates);
# 3. a short paper-preset training run (InvertedPendulum-v5, 6000 env steps, 1000 of them learning) on the
#    GPU, with its learning curve (learning_curve.png).
#
# Python: $PYTHON, else .venv/bin/python when it exists, else python3 (a lent device machine's image holds
# a CUDA torch, numpy, PyYAML, safetensors, matplotlib and pytest, but not MuJoCo or Gymnasium: carry
# their wheels in .whl/, which this script installs into /tmp/site first; docs/training.md, "Devices").
# DEVICE=cpu runs the same steps on the CPU at smoke-test sizes, to check this script where there is no GPU.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/gpu_check}
mkdir -p "$out"
device=${DEVICE:-cuda}
if [ -n "${PYTHON:-}" ]; then py=$PYTHON; elif [ -x .venv/bin/python ]; then py=.venv/bin/python; else py=python3; fi
if ls .whl/*.whl >/dev/null 2>&1; then
  "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
    .whl/*.whl || exit 1
  export PYTHONPATH=/tmp/site${PYTHONPATH:+:$PYTHONPATH}
fi
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
status=0
step() { echo "== $1 ($(date +%T))" | tee -a "$out/summary.txt"; }

step "device"
"$py" - <<'EOF' 2>&1 | tee -a "$out/summary.txt" || status=1
import os, torch
want = os.environ.get('DEVICE', 'cuda')
print('torch', torch.__version__, '| cuda available:', torch.cuda.is_available())
if want.startswith('cuda'):
    assert torch.cuda.is_available(), 'DEVICE=cuda but this torch sees no CUDA device'
    print('device:', torch.cuda.get_device_name(0))
EOF
[ $status -eq 0 ] || { echo "no usable $device device: stopping" | tee -a "$out/summary.txt"; exit 1; }

step "1. CUDA tests"
if [ "$device" = cpu ]; then k='not cuda'; else k='cuda'; fi
timeout 180 "$py" -m pytest -q -p no:cacheprovider test/test_learner.py -k "$k" 2>&1 | tail -5 \
  | tee -a "$out/summary.txt" || status=1

step "2. update throughput at the paper's preset"
if [ "$device" = cpu ]; then n=(--quick --threads 1); else n=(--updates 300); fi
timeout 180 "$py" bench/update_throughput.py --device "$device" "${n[@]}" \
  --json "$out/update_throughput.json" > "$out/update_throughput.log" 2>&1 || status=1
tail -4 "$out/update_throughput.log" | tee -a "$out/summary.txt"
"$py" - "$out/update_throughput.json" <<'EOF' 2>&1 | tee -a "$out/summary.txt" || status=1
import json, sys
d = json.load(open(sys.argv[1]))
ups = d['sspg_updates_per_s']
paper = 1000 * 10 / 50.9  # Table 7: SSPG at UTD 10, 50.9 s per 1000 env steps, acting included
print(f"updates/s on {d['device']}: {ups:.1f} (floor {d['floor_updates_per_s']:.1f}); the paper's "
      f'Table 7 as updates/s (its whole training step): {paper:.0f}; ratio {ups / paper:.2f}')
EOF

step "3. a short paper-preset training run"
if [ "$device" = cpu ]; then steps=600; extra=(--agent sac); else steps=6000; extra=(); fi
timeout 300 "$py" -m sspg_ros.train --config config/paper_mujoco.yaml --env InvertedPendulum-v5 \
  --steps "$steps" --device "$device" --out "$out/run" --fresh --no-progress "${extra[@]}" \
  > "$out/train.log" 2>&1 || status=1
tail -3 "$out/train.log" | tee -a "$out/summary.txt"
"$py" scripts/plot_curves.py --learning-curve "$out/run/metrics.csv" --label "paper preset, $device" \
  --title 'InvertedPendulum-v5, paper preset' --out "$out/learning_curve.png" >> "$out/train.log" 2>&1 \
  || status=1
[ -f "$out/learning_curve.png" ] && echo "learning curve: $out/learning_curve.png" | tee -a "$out/summary.txt"

step "done: status $status"
exit $status
