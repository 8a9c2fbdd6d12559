#!/usr/bin/env bash
# BC baseline through LeRobot's own commands: 50 noisy scripted PushingXY demos -> lerobot-train
# (fire policy; no expert flag in the data, so only the BC actor trains) -> lerobot-eval on 100
# held-out episodes (env seeds from 1000; the demos use seeds from 0).
# Usage: scripts/bc_baseline.sh [output_dir] [steps]
set -euo pipefail
OUT=${1:-outputs/bc_baseline}
STEPS=${2:-5000}
BIN=$(dirname "$0")/../.venv/bin
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled
rm -rf "$OUT"
mkdir -p "$OUT"
"$BIN/lerobot-fire-collect" --env.task=PushingXY-v0 --num_episodes=50 --seed=0 --expert.noise=1 \
    --dataset.repo_id=local/pushing_xy_demos50 --dataset.root="$OUT/demos" --output_dir="$OUT/collect"
start=$(date +%s.%N)
"$BIN/lerobot-train" --policy.type=fire --dataset.repo_id=local/pushing_xy_demos50 \
    --dataset.root="$OUT/demos" --steps="$STEPS" --batch_size=256 --policy.device=cpu \
    --policy.push_to_hub=false --wandb.enable=false --env_eval_freq=0 --num_workers=0 \
    --save_freq="$STEPS" --log_freq=500 --seed=0 --output_dir="$OUT/train"
end=$(date +%s.%N)
"$BIN/lerobot-eval" --policy.path="$OUT/train/checkpoints/last/pretrained_model" --env.type=fire \
    --env.task=PushingXY-v0 --eval.n_episodes=100 --eval.batch_size=10 --policy.device=cpu \
    --seed=1000 --output_dir="$OUT/eval"
python3 - "$OUT" "$start" "$end" <<'PY'
import json, sys
out, start, end = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
info = json.load(open(f"{out}/eval/eval_info.json"))["overall"]
collect = json.load(open(f"{out}/collect/collect.json"))
summary = {"demo_episodes": collect["episodes_recorded"], "demo_frames": collect["frames"],
           "train_seconds": round(end - start, 1), "pc_success": info["pc_success"],
           "n_episodes": info["n_episodes"]}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=2)
print(json.dumps(summary))
PY
