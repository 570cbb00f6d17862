#!/usr/bin/env bash
# Regenerates RESULTS.md's tables under a machine line (CPU, cores, AVX-512, commit, date):
#   table1   each method predicts the test splits of a simulated dataset, the evaluator
#            scores the predictions, and a Markdown table is printed (the default section);
#   selector the gripper selector per object on the same splits (`multigrasp model selector`);
#   table3   clear-the-table on the simulated cell, learned and analytic planners (`demo`).
#
#   scripts/results.sh                       # table1: analytic planner + the embedded default model
#   scripts/results.sh table1 selector table3   # every section
#   MODELS="multitask-nopcgrad=runs/nopcgrad/model.safetensors" scripts/results.sh
#   MODELS="single-task-parallel=runs/parallel/model.safetensors@parallel" scripts/results.sh
#
# A model entry is name=checkpoint[@gripper]; with @gripper only that gripper's rows are
# printed (a single-task model's other head is untrained).
#
# Environment: DATA (dataset root, default data/sim), BIN (multigrasp binary, default
# target/release/multigrasp, built if missing), OUT (work directory, default data/results),
# SAFETY=off (both planners without the support and free-space checks, for comparison).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/sim}
OUT=${OUT:-data/results}
BIN=${BIN:-target/release/multigrasp}
if [[ ! -x "$BIN" ]]; then
  cargo build --release --bin multigrasp
fi
mkdir -p "$OUT"
machine() {
  echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, AVX-512 $(grep -q avx512f /proc/cpuinfo && echo yes || echo no); commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown); $(date -u +%Y-%m-%d)"
}
if [[ "${SAFETY:-on}" == off ]]; then
  for p in ANALYTIC MULTIGRASPNET; do
    export MULTIGRASP_PLANNER__${p}__POSTPROCESS__SUPPORT__ENABLED=false
    export MULTIGRASP_PLANNER__${p}__POSTPROCESS__FREE_SPACE__ENABLED=false
  done
fi
table1() {
echo "$(machine); data $DATA; safety checks ${SAFETY:-on}"
echo
run() { # name planner [weights]
  local name=$1 planner=$2 weights=${3:-}
  local pred="$OUT/pred-$name"
  rm -rf "$pred"
  if [[ -n "$weights" ]]; then
    MULTIGRASP_PLANNER__MULTIGRASPNET__WEIGHTS="$weights" \
      "$BIN" predict --data "$DATA" --split test --out "$pred" --planner "$planner"
  else
    "$BIN" predict --data "$DATA" --split test --out "$pred" --planner "$planner"
  fi
  "$BIN" evaluate --data "$DATA" --predictions "$pred" --method "$name" --out "$OUT/eval-$name.json" >/dev/null
  echo "$OUT/eval-$name.json"
}
files=()
files+=("$(run analytic analytic | tail -1)")
files+=("$(run multitask multigraspnet | tail -1)")
for spec in ${MODELS:-}; do
  name=${spec%%=*} ckpt=${spec#*=} only=both
  if [[ "$ckpt" == *@* ]]; then only=${ckpt##*@}; ckpt=${ckpt%@*}; fi
  files+=("$(run "$name" multigraspnet "$ckpt" | tail -1)@$only")
done
python3 - "${files[@]}" <<'PY'
import json, sys
print("| method | gripper | seen AP | AP0.8 | AP0.4 | similar AP | AP0.8 | AP0.4 | novel AP | AP0.8 | AP0.4 |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for arg in sys.argv[1:]:
    path, _, only = arg.partition("@")
    r = json.load(open(path))
    by = {s["split"]: s for s in r["splits"]}
    for g in ("parallel", "vacuum"):
        if only not in ("", "both", g):
            continue
        cells = []
        for split in ("test_seen", "test_similar", "test_novel"):
            m = by.get(split, {}).get(g)
            cells += ["%.2f" % m[k] if m else "–" for k in ("ap", "ap_08", "ap_04")]
        print("| %s | %s | %s |" % (r["method"], g, " | ".join(cells)))
print()
print("Returned grasps that touch or cross the table (a jaw part > 3 mm below it, a cup contact < 3 mm above it), all test splits:")
print()
print("| method | parallel touching / returned | vacuum touching / returned |")
print("|---|---|---|")
for arg in sys.argv[1:]:
    path, _, only = arg.partition("@")
    r = json.load(open(path))
    c = {k: sum(s.get("support_contacts", {}).get(k, 0) for s in r["splits"]) for k in ("parallel_touching", "parallel_total", "vacuum_touching", "vacuum_total")}
    share = lambda t, n: "%d / %d (%.1f %%)" % (t, n, 100.0 * t / n) if n else "–"
    print("| %s | %s | %s |" % (r["method"], share(c["parallel_touching"], c["parallel_total"]), share(c["vacuum_touching"], c["vacuum_total"])))
PY
}

selector() {
  echo "$(machine); data $DATA"
  echo
  "$BIN" model selector --data "$DATA"
}

table3() {
  echo "$(machine); safety checks ${SAFETY:-on}"
  echo
  echo "learned planner (the default model):"
  "$BIN" demo --quiet --json "$OUT/cell-learned.json"
  echo
  echo "analytic planner:"
  "$BIN" demo --planner analytic --quiet --json "$OUT/cell-analytic.json"
}

sections=("$@")
[[ ${#sections[@]} -eq 0 ]] && sections=(table1)
for section in "${sections[@]}"; do
  case "$section" in
    table1 | selector | table3) "$section" ;;
    *) echo "unknown section '$section' (table1, selector, table3)" >&2; exit 2 ;;
  esac
  echo
done
