#!/usr/bin/env bash
# Kills `im360-gpu run` with SIGKILL at random moments, many times, resuming
# each time in the same folder. Whenever a run gets to its end, its outputs
# must equal those of an uninterrupted run byte for byte, and no temporary
# file may be left; the folder is then emptied and the killing goes on.
#
#   tools/kill_at_random.sh [KILLS] [PRESET] [CONFIG]
#
# KILLS (default 30) kills, each after a random 1 to MAX_S seconds
# (MAX_S=20 by default); PRESET defaults to tiny and CONFIG to the quick
# config. Uses target/release/im360-gpu (build it first; BIN overrides).
set -euo pipefail
kills=${1:-30}
preset=${2:-tiny}
config=${3:-configs/quick.toml}
max_s=${MAX_S:-20}
bin=${BIN:-target/release/im360-gpu}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export WGPU_BACKEND=${WGPU_BACKEND:-vulkan}
run() { "$bin" run --preset "$preset" --config "$config" -o "$1"; }

run "$work/whole" >/dev/null 2>"$work/whole.log"
check() {
  local bad=0
  for f in sfm/cameras.txt sfm/images.txt sfm/points3D.txt geometry/mesh.ply texture/mesh.glb texture/appearance.json; do
    cmp -s "$work/whole/$f" "$work/killed/$f" || { echo "DIFFERS $f"; bad=1; }
  done
  if [ -n "$(find "$work/killed" -name '*.tmp-*')" ]; then echo "temporary files left"; bad=1; fi
  return $bad
}
killed=0 finished=0
while [ "$killed" -lt "$kills" ]; do
  t=$(( (RANDOM % max_s) + 1 ))
  if timeout -s KILL "$t" "$bin" run --preset "$preset" --config "$config" -o "$work/killed" >/dev/null 2>"$work/k.log"; then
    check
    finished=$((finished + 1))
    echo "finished after resuming: outputs equal the uninterrupted run's"
    rm -rf "$work/killed"
  else
    killed=$((killed + 1))
    echo "kill $killed after ${t}s in $(grep -o '== \[[0-9]/[0-9]\] [a-z]*' "$work/k.log" | tail -1 | cut -d' ' -f3)"
  fi
done 2>&1 | grep -v 'Killed'
run "$work/killed" >/dev/null 2>"$work/last.log"
check
echo "all outputs equal the uninterrupted run's"
