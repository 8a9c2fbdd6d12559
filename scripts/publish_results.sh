#!/usr/bin/env bash
# Copy the tables and plots of lerobot-fire-reproduce runs into docs/results/<task>/.
#   scripts/publish_results.sh pushing_xy pick_and_place_xy pick_and_place_6dof
set -euo pipefail
for task in "$@"; do
    src="outputs/reproduce/$task"
    dst="docs/results/$task"
    test -f "$src/results.md" || { echo "no $src/results.md: run lerobot-fire-reproduce --task=$task" >&2; exit 1; }
    mkdir -p "$dst"
    cp "$src/results.md" "$src/results.json" "$src/jobs.json" "$src"/*.png "$dst/"
    echo "$dst: $(ls "$dst" | tr '\n' ' ')"
done
