#!/usr/bin/env bash
# The soak with overload against one `multigrasp serve` process on this machine (its
# resident memory read through --server-pid): capacity, then open-loop and PlanStream load
# at 2x and 4x it; exits 1 when a requirement breaks.
# Needs the release binaries: cargo build --release -p multigrasp -p multigrasp-clients
# Usage: [PLANNER=multigraspnet] clients/bench/soak.sh [loadgen args, e.g. --soak 600 --points 20000]
set -euo pipefail
BIN="${CARGO_TARGET_DIR:-target}/release"
RUST_LOG=warn "$BIN/multigrasp" serve --no-metrics --planner "${PLANNER:-analytic}" --listen 127.0.0.1:50073 &
server=$!
trap 'kill "$server" 2>/dev/null || true' EXIT
until "$BIN/multigrasp" health --addr 127.0.0.1:50073 >/dev/null 2>&1; do sleep 0.2; done
"$BIN/multigrasp-loadgen" --target http://127.0.0.1:50073 --server-pid "$server" "$@"
