#!/usr/bin/env bash
# Env throughput of one task with both 128² tactile images on the GPU, for several XLA flag sets and substep
# counts, each in its own process (a flag this XLA does not know then fails only its own row).
#   TASK=bi_reorient SIZES=8192,32768 bash benchmarks/gpu_bench.sh 'NAME|XLA_FLAGS|bench flags' ...
# Writes $OUT/bench_NAME.json per spec and $OUT/bench.log (every run's rows).
set -u
out=${OUT:-out}
mkdir -p "$out"
for spec in "$@"; do
  IFS='|' read -r name flags extra <<< "$spec"
  echo "== $(date +%T) t=${SECONDS}s $name XLA_FLAGS='$flags' $extra" | tee -a "$out/bench.log"
  # shellcheck disable=SC2086
  if XLA_FLAGS="$flags" timeout 300 python3 -m bitouch_mjx.bench --tasks "${TASK:-bi_reorient}" \
      --num-envs "${SIZES:-8192,32768}" --steps 10 --images on --image-size 128 --no-train $extra \
      --json "$out/bench_$name.json" >> "$out/bench.log" 2>&1; then
    grep " num_envs .*env steps/s" "$out/bench.log" | tail -n "$(tr "," "\n" <<< "${SIZES:-8192,32768}" | wc -l)"
  else
    echo "== $name failed: rc=$?" | tee -a "$out/bench.log"
  fi
done
