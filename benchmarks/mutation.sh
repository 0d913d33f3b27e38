#!/usr/bin/env bash
# Mutation testing of AeroNet's core modules with mutmut 3 (slow: not run by CI).
#
# Each module is mutated in its own scratch copy of the repository, and each mutant runs only
# the tests that cover the mutated function (mutmut's coverage stats), drawn from the module's
# fast test files below. Kill rate = (killed + timeout) / all mutants; "no tests" and
# "survived" both count as not killed.
#
# Usage:  benchmarks/mutation.sh [MODULE_KEY ...]     (no key: every module, in table order)
#         benchmarks/mutation.sh --list
# Environment:
#   MUTATION_DIR   scratch copies and per-module results (default /tmp/aeronet-mutation)
#   MUTATION_JOBS  mutants run in parallel (default 1; the machine is shared)
#   MUTATION_SAMPLE  run every Nth mutant only (default 1: all), a deterministic sample by
#                  mutant name for the big modules on a busy machine; say so when quoting it
#   MUTATION_NAMES  a file of mutant names (one per line, e.g. a previous run's survivors):
#                  run only those, to re-check survivors after tests were added (the tests
#                  only grow, so mutants killed before stay killed); say so when quoting it
#   MUTATION_TIMEOUT_MULTIPLIER  mutmut's timeout_multiplier (default 50: a loaded machine
#                  makes the default 15 kill slow-but-correct runs as "timeouts")
# Output: $MUTATION_DIR/summary.tsv (one line per module), $MUTATION_DIR/<key>/results.txt
# (every mutant and its status) and $MUTATION_DIR/<key>/survivors.diff (diffs of survivors).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${MUTATION_DIR:-/tmp/aeronet-mutation}"
JOBS="${MUTATION_JOBS:-1}"
SAMPLE="${MUTATION_SAMPLE:-1}"
NAMES="${MUTATION_NAMES:-}"
TMULT="${MUTATION_TIMEOUT_MULTIPLIER:-50}"

# key | module(s) to mutate (space separated) | test files (space separated). The selections
# are the fast behavioural tests: slow suites (tests/test_mobility.py's 500-slot run,
# tests/test_envs.py's env API checks) would multiply the run time for little gain.
MODULES=(
  "qos_heuristic|aeronet/allocation/qos_heuristic.py|tests/test_behaviour_allocation.py tests/test_allocation_cases.py"
  "association|aeronet/core/association.py|tests/test_behaviour_association.py"
  "reward|aeronet/envs/reward.py|tests/test_behaviour_reward.py"
  "hybrid|aeronet/mobility/hybrid.py|tests/test_behaviour_mobility.py"
  "planners|aeronet/planners/baselines.py aeronet/planners/greedy.py aeronet/core/kmeans.py aeronet/core/lookahead.py|tests/test_behaviour_planners.py tests/test_lookahead.py"
  "membership|aeronet/mobility/membership.py|tests/test_mobility_membership.py tests/test_behaviour_mobility.py"
  "motion|aeronet/core/motion.py|tests/test_mobility_motion.py"
  "channel|aeronet/channel/fading.py aeronet/channel/los_geometric.py aeronet/channel/los_statistical.py aeronet/channel/rate.py|tests/test_channel.py tests/test_los.py"
  "dual_ascent|aeronet/allocation/dual_ascent.py aeronet/allocation/dual_ascent_steps.py|tests/test_allocation_dual.py"
  "allocators|aeronet/allocation/equal.py aeronet/allocation/exact.py aeronet/allocation/proportional_fair.py aeronet/allocation/common.py|tests/test_allocation_cases.py tests/test_allocation_exact.py tests/test_behaviour_allocation.py"
)

if [[ "${1:-}" == "--list" ]]; then
  for row in "${MODULES[@]}"; do echo "${row%%|*}: $(cut -d'|' -f2 <<<"$row")"; done
  exit 0
fi
command -v mutmut >/dev/null || { echo "mutmut not found: pip install -e '.[test]'" >&2; exit 1; }

mkdir -p "$OUT"
SUMMARY="$OUT/summary.tsv"
[[ -f "$SUMMARY" ]] || printf "module\tkilled\ttimeout\tsurvived\tno_tests\tother\ttotal\tkill_rate\n" >"$SUMMARY"

run_one() {
  local key="$1" sources="$2" tests="$3" dir="$OUT/$1"
  rm -rf "$dir" && mkdir -p "$dir"
  # A clean copy: the package, the tests, the scenarios they read, the project file.
  cp -r "$ROOT/aeronet" "$ROOT/tests" "$ROOT/scenarios" "$ROOT/pyproject.toml" "$dir/"
  find "$dir" -name __pycache__ -prune -exec rm -rf {} +
  {
    echo "[mutmut]"
    echo "source_paths=aeronet"
    echo "only_mutate="
    for s in $sources; do echo "    $s"; done
    echo "pytest_add_cli_args_test_selection="
    for t in $tests; do echo "    $t"; done
    echo "pytest_add_cli_args=-p no:cacheprovider"
    echo "also_copy=scenarios"
    # torch is not fork-safe after use: fork each mutant from a clean server process.
    echo "process_isolation=forkserver"
    echo "use_git_change_detection=false"
    echo "timeout_multiplier=$TMULT"
  } >"$dir/setup.cfg"
  echo "== $key: mutating $sources with $tests (every ${SAMPLE}th mutant)" >&2
  local names=()
  if [[ -n "$NAMES" ]]; then
    # Only the listed mutants of this module (the names carry the module path).
    mapfile -t names < <(grep -F "$(tr ' ' '\n' <<<"$sources" | sed 's#/#.#g; s#\.py$#.#')" "$NAMES" | sed 's/^ *//; s/: [a-z ]*$//' | sort -u)
    (cd "$dir" && OMP_NUM_THREADS=1 nice -n 19 mutmut run "no.such.mutant*" >"$dir/prepare.log" 2>&1) || true
  elif [[ "$SAMPLE" -gt 1 ]]; then
    # Generate the mutants and the coverage stats without running any, then pick the sample.
    (cd "$dir" && OMP_NUM_THREADS=1 nice -n 19 mutmut run "no.such.mutant*" >"$dir/prepare.log" 2>&1) || true
    (cd "$dir" && mutmut results --all true 2>/dev/null) | sed 's/^ *//; s/: [a-z ]*$//' | sort >"$dir/all.txt"
    mapfile -t names < <(awk -v n="$SAMPLE" 'NR % n == 1 || n == 1' "$dir/all.txt")
  fi
  (cd "$dir" && OMP_NUM_THREADS=1 nice -n 19 mutmut run --max-children "$JOBS" "${names[@]}" >"$dir/run.log" 2>&1) ||
    echo "   mutmut exited non-zero (see $dir/run.log)" >&2
  (cd "$dir" && mutmut results --all true 2>/dev/null) >"$dir/results.all.txt" || true
  if [[ ${#names[@]} -gt 0 ]]; then
    printf '%s\n' "${names[@]}" >"$dir/sample.txt"
    awk 'NR == FNR { keep[$0] = 1; next } { n = $1; sub(/:$/, "", n) } n in keep' \
      "$dir/sample.txt" "$dir/results.all.txt" >"$dir/results.txt"
  else
    cp "$dir/results.all.txt" "$dir/results.txt"
  fi
  local killed timeout survived notests total other rate
  killed=$(grep -c ': killed$' "$dir/results.txt" || true)
  timeout=$(grep -c ': timeout$' "$dir/results.txt" || true)
  survived=$(grep -c ': survived$' "$dir/results.txt" || true)
  notests=$(grep -c ': no tests$' "$dir/results.txt" || true)
  total=$(grep -c ': ' "$dir/results.txt" || true)
  other=$((total - killed - timeout - survived - notests))
  rate=$(awk -v k="$((killed + timeout))" -v t="$total" 'BEGIN{printf (t ? "%.1f%%" : "n/a"), 100 * k / t}')
  printf "%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n" "$key" "$killed" "$timeout" "$survived" "$notests" \
    "$other" "$total" "$rate" | tee -a "$SUMMARY"
  : >"$dir/survivors.diff"
  # (no survivors: grep finds nothing, which must not end the run under `set -e -o pipefail`)
  { grep -E ': (survived|no tests)$' "$dir/results.txt" || true; } | sed 's/^ *//; s/: [a-z ]*$//' |
    while read -r name; do (cd "$dir" && mutmut show "$name" >>"$dir/survivors.diff" 2>&1) || true; done
}

keys=("$@")
for row in "${MODULES[@]}"; do
  key="${row%%|*}"
  if [[ ${#keys[@]} -gt 0 ]] && [[ ! " ${keys[*]} " == *" $key "* ]]; then continue; fi
  IFS='|' read -r _ sources tests <<<"$row"
  run_one "$key" "$sources" "$tests"
done
echo "summary: $SUMMARY" >&2
