#!/usr/bin/env bash
# Two tools/vcan-vm runs at once in one checkout: each must get its own output and its own
# exit code. Each run's command waits (inside its VM) until it sees the other's marker in the
# shared workspace, so the runs provably overlap; then it prints its name and exits with its
# own code.
set -euo pipefail
cd "$(dirname "$0")/../.."
vm=${VCAN_VM:-tools/vcan-vm}
runs() { ls -d .vcan-vm/run.* 2>/dev/null | wc -l || true; }
runs_before=$(runs)
meet=$(mktemp -d "$PWD/.vcan-vm-meet.XXXXXX")
trap 'rm -rf "$meet"' EXIT
side() { # NAME OTHER CODE
  echo "touch $meet/$1; i=0; while [ ! -f $meet/$2 ] && [ \$i -lt 600 ]; do sleep 0.5; i=\$((i+1)); done; [ -f $meet/$2 ] && echo \"$1 met $2 on \$(ip -br link show vcan0 | cut -d' ' -f1)\"; exit $3"
}
"$vm" --timeout 600 -- sh -c "$(side first second 3)" > "$meet/first.out" 2>&1 &
a=$!
"$vm" --timeout 600 -- sh -c "$(side second first 5)" > "$meet/second.out" 2>&1 &
b=$!
set +e
wait "$a"; rc_a=$?
wait "$b"; rc_b=$?
set -e
fail=0
check() { if "$@"; then :; else echo "vcan-vm concurrent: failed: $*"; fail=1; fi; }
check [ "$rc_a" -eq 3 ]
check [ "$rc_b" -eq 5 ]
check grep -qx 'first met second on vcan0' "$meet/first.out"
check grep -qx 'second met first on vcan0' "$meet/second.out"
check [ "$(grep -c 'met' "$meet/first.out")" -eq 1 ]
check [ "$(grep -c 'met' "$meet/second.out")" -eq 1 ]
check [ "$(runs)" -eq "$runs_before" ]
if [ "$fail" -ne 0 ]; then
  echo "-- first (exit $rc_a):"; cat "$meet/first.out"; echo "-- second (exit $rc_b):"; cat "$meet/second.out"
  exit 1
fi
echo "vcan-vm concurrent: 2 runs at once, each its own output and exit code (3 and 5)"
