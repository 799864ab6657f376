#!/bin/sh
# The end-to-end scenarios over real SocketCAN, run with vcan0 up (tools/vcan-vm runs this
# inside a VM where the host kernel has no CAN): the simulated hand on vcan0, python-canopen
# and python-can as the peers, can-utils' cansend injecting malformed frames and candump
# recording what crosses. Ends with "vcan: N passed, N failed".
set -u
py=${MYOHAND_PYTHON:-tools/python}
sim=${MYOHAND_SIM:-target/debug/myohand-sim}
dump=/tmp/vcan-candump.log
tool=${MYOHAND_TOOL:-target/debug/myohand}
pass=0
fail=0
run() {
  desc=$1
  shift
  if "$@" > /tmp/vcan-step.log 2>&1; then
    pass=$((pass + 1)); echo "ok   $desc"
  else
    fail=$((fail + 1)); echo "FAIL $desc"; cat /tmp/vcan-step.log
  fi
}
fresh_hand() {
  [ -n "${simpid:-}" ] && kill "$simpid" 2>/dev/null && wait "$simpid" 2>/dev/null
  "$sim" --bus vcan0 --seconds 300 "$@" 2>/tmp/vcan-sim.log &
  simpid=$!
  sleep 1
}

candump -L -r 16777216 vcan0 > "$dump" &
dumppid=$!
fresh_hand
run "python-canopen drives the hand over SocketCAN (NMT, heartbeat, SDO expedited/segmented/block, PDO, EMCY, store)" \
  sh -c "$py tests/python/interop_node.py od/myohand.eds --interface socketcan --channel vcan0 | tee /dev/stderr | grep -q '9 passed, 0 failed'"
fresh_hand
run "malformed frames from cansend get no answer and change nothing" $py tests/python/vcan_checks.py malformed
fresh_hand
run "a command timeout stops the hand with EMCY 0xFF01" $py tests/python/vcan_checks.py command-timeout
fresh_hand
run "master heartbeat loss: EMCY 0x8130, then the error reset" $py tests/python/vcan_checks.py heartbeat-loss
fresh_hand
run "myohand over SocketCAN: set with a unit, read back, grip" sh -c \
  "MYOHAND_KEY=0x4D594F48 $tool --bus vcan0 set grip.max-force.opposed 42N >/dev/null && \
   $tool --bus vcan0 get grip.max-force.opposed --json | grep -q '\"value\": 42.0' && \
   $tool --bus vcan0 grip close --duration 900ms --json | grep -q '\"aperture_mm\"'"
fresh_hand
run "myohand over SocketCAN: info, params, scan, monitor, test closing-time, profile export and diff (TOML and DCF), store" sh -c \
  "export MYOHAND_KEY=0x4D594F48; \
   $tool --bus vcan0 info --json | grep -q '\"serial\"' && \
   $tool --bus vcan0 params grip --json | grep -q 'grip.max-force.opposed' && \
   $tool --bus vcan0 scan --json | grep -q '\"myohand\": true' && \
   $tool --bus vcan0 monitor --duration 600ms --every 200ms | grep -q 'aperture' && \
   $tool --bus vcan0 test closing-time --json | grep -q '\"closing_time_s\"' && \
   $tool --bus vcan0 profile export /tmp/vcan-profile.toml > /dev/null && \
   $tool --bus vcan0 profile diff /tmp/vcan-profile.toml | grep -q 'already has every setting' && \
   $tool --bus vcan0 profile export /tmp/vcan-profile.dcf > /dev/null && \
   $tool --bus vcan0 profile diff /tmp/vcan-profile.dcf | grep -q 'already has every setting' && \
   $tool --bus vcan0 store > /dev/null"
# A simulated patient at 60 % of a maximal contraction on the close site: 25 + 480 = 505
# counts (5 % noise, a little fatigue); fit switches TPDO4 on and prints a line per sample.
fresh_hand --emg 0.6,0
run "myohand fit over SocketCAN: the simulated patient's contraction, a line per TPDO4 sample" sh -c \
  "$tool --bus vcan0 fit --duration 1s > /tmp/vcan-fit.txt; \
   n=\$(awk '\$3 == \"close\" && \$4 >= 430 && \$4 <= 560' /tmp/vcan-fit.txt | wc -l); \
   [ \"\$n\" -ge 30 ] || { echo \"\$n samples at the contraction's level\"; cat /tmp/vcan-fit.txt; false; }"
kill "$simpid" 2>/dev/null
wait "$simpid" 2>/dev/null
simpid=
# The bound of issue 13: the simulated hand (plant and all) answers an SDO within 1.3x of the
# bare CANopen node on the same bus in the same run, and its TPDO1 event timer keeps its
# 20 ms (goal: 1 ms at the 99th percentile, reported). (Only its own nodes on the bus: it runs node 16.)
run "the simulated hand answers an SDO within 1.3x of the bare node (medians); its TPDO1 timer jitter beside the bare node's" \
  "${MYOHAND_VCAN_BENCH:-target/debug/vcan-bench}" sim-hand --check
grep '^|' /tmp/vcan-step.log
scenario=tests/scenarios/grip_ball.toml
run "the same scenario file gives the same outcome in process and on SocketCAN" sh -c \
  "\"$sim\" --scenario $scenario --in-process --json > /tmp/vcan-inproc.json && \
   \"$sim\" --bus vcan0 --scenario $scenario --json > /tmp/vcan-socketcan.json && \
   $py -c 'import json,sys; a=json.load(open(\"/tmp/vcan-inproc.json\")); b=json.load(open(\"/tmp/vcan-socketcan.json\")); print(a); print(b); same=all(a[k]==b[k] for k in (\"state\",\"grip_mode\",\"faults\",\"grip_cycles\")) and abs(a[\"aperture_mm\"]-b[\"aperture_mm\"])<=1.0 and abs(a[\"force_n\"]-b[\"force_n\"])<=1.5; sys.exit(0 if same else 1)'"
sleep 0.2
kill "$dumppid" 2>/dev/null
run "candump recorded boot-up, heartbeats, SDO and EMCY traffic in its log format" \
  sh -c "grep -q ' vcan0 710#00$' $dump && grep -q ' vcan0 710#7F$' $dump && grep -q ' vcan0 590#' $dump && grep -q ' vcan0 090#3081' $dump"
run "myohand reads the log candump wrote" sh -c "$tool log check $dump | grep -q ' frames over '"
# And the other way: canplayer replays a log myohand recorded, candump sees its frames.
"$tool" log record /tmp/vcan-ours.log --duration 300ms --start > /dev/null
candump -n 10 vcan0 > /tmp/vcan-replayed.log &
catcher=$!
sleep 0.3
canplayer -I /tmp/vcan-ours.log
sleep 0.3
kill "$catcher" 2>/dev/null
run "canplayer replays a log myohand recorded" sh -c "grep -q '190' /tmp/vcan-replayed.log"
# The gateway's scenarios (boot, 309-3, a second node type from its EDS, EMCY, heartbeat
# loss, hand swap with profile restore, the interface going down and up, recording).
MYOHAND_GATEWAY=${MYOHAND_GATEWAY:-target/debug/myohand-gateway} MYOHAND_PYTHON=$py MYOHAND_TOOL=$tool MYOHAND_SIM=$sim \
  ${MYOHAND_VCAN_GATEWAY:-target/debug/vcan-gateway} | tee /tmp/vcan-gw-checks.log
gw_pass=$(sed -n 's/^gateway: \([0-9]*\) passed.*/\1/p' /tmp/vcan-gw-checks.log)
gw_fail=$(sed -n 's/^gateway: [0-9]* passed, \([0-9]*\) failed/\1/p' /tmp/vcan-gw-checks.log)
pass=$((pass + ${gw_pass:-0}))
fail=$((fail + ${gw_fail:-1}))
echo "vcan: $pass passed, $fail failed"
[ "$fail" -eq 0 ]
