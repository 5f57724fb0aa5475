#!/bin/bash
# run.sh BIN_DIR LABEL SEEDS... : warehouse x32 over Zenoh, one process per node
bin=$1; label=$2; shift 2
for seed in "$@"; do
  out=${OUT:-/tmp/md}/$label-s$seed
  /usr/bin/time -v $bin/sim-fleet run --world warehouse --agents 32 --seed $seed --bus zenoh --processes --bin-dir $bin --report $out.json --heartbeat-s 0 > $out.log 2> $out.err
  echo "$label seed $seed rc=$?"
done
