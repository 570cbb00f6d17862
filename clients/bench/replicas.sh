#!/usr/bin/env bash
# Replica scaling in one run: three `multigrasp serve` processes on loopback ports, then
# multigrasp-loadgen over the first 1, 2 and 3 of them (client-side round robin).
# Needs the release binaries: cargo build --release -p multigrasp -p multigrasp-clients
# Usage: [PLANNER=multigraspnet] clients/bench/replicas.sh [loadgen args, e.g. --concurrency 6 --frames 120]
set -euo pipefail
BIN="${CARGO_TARGET_DIR:-target}/release"
PORTS=(50061 50062 50063)
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
targets=()
for p in "${PORTS[@]}"; do
    RUST_LOG=warn "$BIN/multigrasp" serve --no-metrics --planner "${PLANNER:-analytic}" --listen "127.0.0.1:$p" &
    pids+=($!)
    targets+=(--target "http://127.0.0.1:$p")
done
# The loadgen's warm-up frames retry (UNAVAILABLE) until the servers listen.
"$BIN/multigrasp-loadgen" --sweep-replicas "${targets[@]}" "$@"
