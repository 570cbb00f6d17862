#!/usr/bin/env bash
# Batcher on (max_batch_size 4, the default) against off (max_batch_size 1) in one run:
# two `multigrasp serve` processes, measured one after the other by one loadgen.
# Needs the release binaries: cargo build --release -p multigrasp -p multigrasp-clients
# Usage: [PLANNER=multigraspnet] clients/bench/batcher.sh [loadgen args, e.g. --concurrency 1,4,16 --frames 64]
set -euo pipefail
BIN="${CARGO_TARGET_DIR:-target}/release"
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
RUST_LOG=warn "$BIN/multigrasp" serve --no-metrics --planner "${PLANNER:-analytic}" --listen 127.0.0.1:50071 &
pids+=($!)
RUST_LOG=warn MULTIGRASP_BATCHER__MAX_BATCH_SIZE=1 "$BIN/multigrasp" serve --no-metrics --planner "${PLANNER:-analytic}" --listen 127.0.0.1:50072 &
pids+=($!)
"$BIN/multigrasp-loadgen" --each-target --label "batcher on (4),batcher off (1)" \
    --target http://127.0.0.1:50071 --target http://127.0.0.1:50072 "$@"
