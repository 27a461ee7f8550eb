#!/usr/bin/env bash
# Run the full test suite N times in a row in a new virtual environment, with a busy loop on every core
# beside it, and count the runs that pass, fail or abort (a fatal signal in the pytest process).
#
#   tools/suite_under_load.sh [RUNS=10] [VENV=.venv-load]
#
# Prints one line per run and a summary; exits 1 when any run did not pass. The busy loops end with it.
set -uo pipefail
cd "$(dirname "$0")/.."
runs=${1:-10}
venv=${2:-.venv-load}

if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q ".[test]" || exit 1
fi

loops=()
for _ in $(seq "$(nproc)"); do
  python3 -c "while True: pass" &
  loops+=($!)
done
trap 'kill "${loops[@]}" 2>/dev/null' EXIT

passed=0 failed=0 aborted=0
for i in $(seq "$runs"); do
  start=$(date +%s)
  "$venv/bin/python" -m pytest -q -p no:cacheprovider >"/tmp/suite_under_load.$i.log" 2>&1
  rc=$?
  took=$(( $(date +%s) - start ))
  summary=$(grep -E '^[0-9]+ (passed|failed)|passed|failed' "/tmp/suite_under_load.$i.log" | tail -n 1)
  if [ "$rc" -eq 0 ]; then
    passed=$((passed + 1)); verdict=passed
  elif [ "$rc" -gt 128 ] || grep -q "Fatal Python error" "/tmp/suite_under_load.$i.log"; then
    aborted=$((aborted + 1)); verdict="ABORTED (rc $rc)"
  else
    failed=$((failed + 1)); verdict="failed (rc $rc)"
  fi
  echo "run $i: $verdict in ${took} s: $summary"
done
echo "$runs runs with $(nproc) busy loops beside them: $passed passed, $failed failed, $aborted aborted"
[ "$passed" -eq "$runs" ]
