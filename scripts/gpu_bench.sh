#!/usr/bin/env bash
# The model's forward and a training step on burn's wgpu backend, beside the CPU in the same
# run: for a machine with a GPU (wgpu picks its default adapter; CUBECL_WGPU_DEFAULT_DEVICE
# overrides it). Prints the tables for BENCHMARKS.md (forward) and crates/train/BENCHMARKS.md
# (training step); the numbers belong there with the GPU's name.
#
#   scripts/gpu_bench.sh [training data dir, default data/sim-train40]
set -euo pipefail
cd "$(dirname "$0")/.."
data="${1:-data/sim-train40}"
cargo build --release --features wgpu --bin multigrasp
cargo build --release --workspace --example step_profile
bin=target/release
[ -n "${CARGO_TARGET_DIR:-}" ] && bin="$CARGO_TARGET_DIR/release"
cloud=$(mktemp --suffix=.ply)
"$bin/multigrasp" synthetic-cloud --output "$cloud" --points 20000
for backend in fast wgpu; do
  echo "## forward, backend $backend"
  "$bin/multigrasp" model bench --input "$cloud" --iters 10 --backend "$backend"
done
for backend in cpu wgpu; do
  echo "## training step, backend $backend"
  "$bin/examples/step_profile" --config configs/train/default.toml --data "$data" --steps 30 --warmup 5 --quiet --backend "$backend"
done
rm -f "$cloud"
