#!/usr/bin/env bash
# Regenerates the tables of BENCHMARKS.md and the crates' BENCHMARKS.md: each section's
# command, in order, under a machine line (CPU, cores, AVX-512, commit, date). The output is
# Markdown-ready text; paste each table over the one of the same section.
#
#   scripts/bench.sh              # every section (≈ 1 h on 2 cores, most of it the model forward)
#   scripts/bench.sh serving memory safety   # only these sections
#
# Sections: serving memory binaries seal collision safety zbuffer replicas batcher
#           batcher-learned forward forward-default kernels scene model-bench
# The VM is shared: read the ratios measured in the same run, not lone absolute times.
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=${CARGO_TARGET_DIR:-target}
ALL=(serving memory binaries seal collision safety zbuffer replicas batcher batcher-learned forward forward-default kernels scene model-bench train train-kernels)
SECTIONS=("$@")
[[ ${#SECTIONS[@]} -eq 0 ]] && SECTIONS=("${ALL[@]}")

machine() {
  echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, AVX-512 $(grep -q avx512f /proc/cpuinfo && echo yes || echo no); commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown); $(date -u +%Y-%m-%d)"
}
section() { # title command...
  echo
  echo "## $1"
  echo
  shift
  echo "\$ $*"
  machine
  echo
}
release() {
  cargo build --release -q -p multigrasp -p multigrasp-clients
}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for s in "${SECTIONS[@]}"; do
  case "$s" in
    serving)
      section "Serving: the batcher's overhead" cargo bench -p multigrasp --bench serving -- --frames 16
      cargo bench -q -p multigrasp --bench serving -- --frames 16 ;;
    memory)
      release
      section "Memory of one frame" "/usr/bin/time -v multigrasp plan --planner P --input CLOUD"
      bin="$TARGET/release/multigrasp"
      "$bin" synthetic-cloud --output "$work/s20k.ply" --points 20000 >/dev/null
      "$bin" synthetic-cloud --output "$work/s900k.ply" --points 921600 >/dev/null
      echo "| planner | frame | plan ms | peak RSS |"
      echo "|---|---|---|---|"
      for planner in analytic multigraspnet; do
        for f in s20k s900k; do
          line=$(/usr/bin/time -v "$bin" plan --planner "$planner" --input "$work/$f.ply" 2>"$work/time.txt" | head -1)
          ms=$(sed -E 's/.* ([0-9.]+) ms$/\1/' <<<"$line")
          kb=$(grep 'Maximum resident' "$work/time.txt" | awk '{print $NF}')
          echo "| $planner | $f | $ms | $(awk -v k="$kb" 'BEGIN{printf "%.1f MiB", k/1024}') |"
        done
      done ;;
    binaries)
      release
      section "Release binary" ls -l "$TARGET/release/multigrasp*"
      echo "| binary | size |"
      echo "|---|---|"
      for b in multigrasp multigrasp-cell multigrasp-loadgen multigrasp-arm; do
        [[ -x "$TARGET/release/$b" ]] && echo "| \`$b\` | $(awk -v s="$(stat -c %s "$TARGET/release/$b")" 'BEGIN{printf "%.1f MiB", s/1048576}') |"
      done ;;
    seal)
      section "The cup seal fit's cost per frame" cargo bench -p multigrasp --bench postprocess_checks -- --check seal --frames 12 --repeats 5
      cargo bench -q -p multigrasp --bench postprocess_checks -- --check seal --frames 12 --repeats 5 ;;
    collision)
      section "The parallel collision check on the whole cloud" cargo bench -p multigrasp --bench postprocess_checks -- --check collision --frames 12 --repeats 5
      cargo bench -q -p multigrasp --bench postprocess_checks -- --check collision --frames 12 --repeats 5 ;;
    safety)
      section "The support and free-space checks at 300 000 points" cargo bench --workspace --bench postprocess_checks -- --check safety --frames 6 --repeats 5 --points 300000
      cargo bench -q --workspace --bench postprocess_checks -- --check safety --frames 6 --repeats 5 --points 300000 ;;
    zbuffer)
      section "z-buffers and seed patches of 300 000 points" cargo bench -p multigrasp-geometry --bench kernels -- 'range_image|near_queries'
      cargo bench -q -p multigrasp-geometry --bench kernels -- 'range_image|near_queries' 2>&1 | grep -E -B1 'time:' | grep -v -E '^(--|Benchmarking)' ;;
    replicas)
      section "Client-side balancing over replicas" clients/bench/replicas.sh --concurrency 6 --frames 300
      clients/bench/replicas.sh --concurrency 6 --frames 300 ;;
    batcher)
      section "The batcher through the load generator (analytic)" clients/bench/batcher.sh --concurrency 1,4,16 --frames 160
      clients/bench/batcher.sh --concurrency 1,4,16 --frames 160 ;;
    batcher-learned)
      section "The learned planner through the batcher" PLANNER=multigraspnet clients/bench/batcher.sh --concurrency 1,4,16 --frames 160
      PLANNER=multigraspnet clients/bench/batcher.sh --concurrency 1,4,16 --frames 160 ;;
    forward)
      section "MultiGraspNet forward (full width, untrained)" cargo bench -p multigrasp-model --bench forward -- nomatch
      cargo bench -q -p multigrasp-model --bench forward -- nomatch ;;
    forward-default)
      section "MultiGraspNet forward (the shipped model)" MG_BENCH_WEIGHTS=models/multigraspnet-default.safetensors cargo bench -p multigrasp-model --bench forward -- nomatch
      MG_BENCH_WEIGHTS=models/multigraspnet-default.safetensors cargo bench -q -p multigrasp-model --bench forward -- nomatch ;;
    kernels)
      section "Geometry kernels (criterion)" cargo bench -p multigrasp-geometry --bench kernels
      cargo bench -q -p multigrasp-geometry --bench kernels 2>&1 | grep -E -B1 'time:' | grep -v -E '^(--|Benchmarking)' ;;
    scene)
      section "Scene generation" cargo bench -p multigrasp-sim --bench scene
      cargo bench -q -p multigrasp-sim --bench scene ;;
    model-bench)
      release
      section "The forward and the served pipeline on one cloud" multigrasp model bench --input CLOUD
      "$TARGET/release/multigrasp" synthetic-cloud --output "$work/s20k.ply" --points 20000 >/dev/null
      "$TARGET/release/multigrasp" model bench --input "$work/s20k.ply" ;;
    train)
      # A 40-scene training set (≈ 20 min on 2 cores the first time), then both configurations.
      data="${TRAIN_DATA:-data/sim-train40}"
      [ -f "$data/dataset.json" ] || cargo run -q --release -- dataset generate --scenes 40 --split train --out "$data"
      cargo build -q --release --workspace --example step_profile
      section "A training step, fast path against the reference" step_profile --config configs/train/default.toml --data "$data" --steps 220 --warmup 160 --compare-reference
      "$TARGET/release/examples/step_profile" --config configs/train/default.toml --data "$data" --steps 220 --warmup 160 --quiet --compare-reference
      section "A training step, full width" step_profile --config configs/train/full-width.toml --data "$data" --steps 30 --warmup 8 --compare-reference
      "$TARGET/release/examples/step_profile" --config configs/train/full-width.toml --data "$data" --steps 30 --warmup 8 --quiet --compare-reference ;;
    train-kernels)
      section "Training kernels (criterion)" cargo bench --workspace --bench train_ops
      cargo bench -q --workspace --bench train_ops 2>&1 | grep -E -B1 'time:' | grep -v -E '^(--|Benchmarking)' ;;
    *)
      echo "unknown section '$s' (one of: ${ALL[*]})" >&2
      exit 2 ;;
  esac
done
