#!/bin/bash
# usage: speed.sh BIN LABEL  -> appends rows to /tmp/speed-LABEL.txt
BIN=$1; L=$2; OUT=/tmp/speed-$L.txt; : > $OUT
run() {
  local name="$1"; shift
  /usr/bin/time -v $BIN run "$@" --heartbeat-s 0 > /tmp/speed-run.out 2> /tmp/speed-run.err
  local done=$(grep -E "^done:" /tmp/speed-run.out | sed -E 's/done: ([a-z ]+):.*after ([0-9]+) s simulated \(([0-9.]+) s wall, ([0-9]+)× real time\)/\1|\2|\3|\4/')
  local cov=$(grep -E "^coverage" /tmp/speed-run.out | sed -E 's/coverage ([0-9.]+) %.*/\1/')
  local plan=$(grep -E "planning p50" /tmp/speed-run.out | sed -E 's/.*planning p50 ([0-9.]+) ms p95 ([0-9.]+) ms(, merge p50 ([0-9.]+) ms p95 ([0-9.]+) ms)?.*/\1|\2|\4|\5/')
  local scans=$(grep -E "^scans" /tmp/speed-run.out | sed -E 's/scans ([0-9]+) .*/\1/')
  local rss=$(grep "Maximum resident" /tmp/speed-run.err | awk '{print $6}')
  echo "$name|$done|$cov|$scans|$plan|$((rss/1024))" >> $OUT
}
run "office x1" --world office --agents 1 --seed 1
run "room-map x1" --world room-map --agents 1 --seed 1
run "room-map x1 (3.5 m, r 0.1)" --world room-map --agents 1 --seed 1 --range-max-m 3.5 --robot-radius-m 0.1
run "warehouse x1" --world warehouse --agents 1 --seed 1
run "warehouse x8" --world warehouse --agents 8 --seed 1
run "warehouse x32" --world warehouse --agents 32 --seed 1
if [ "$3" = "64" ]; then run "warehouse x64" --world warehouse --agents 64 --seed 1; fi
