#!/usr/bin/env bash
# Build the development set of photoreal homes: render each with Blender
# Cycles (tools/blender of the shared folder), add the capture effects
# (capture_effects.py), list its covisible pairs (wide_pairs.py), and add
# the real ZInD pair.
#
#   tools/devset/build.sh OUT [HOME ...]
#
# OUT/raw/NAME holds the renders, OUT/NAME the capture with effects. A home
# already built is kept (delete its folder to build it again). Needs
# `apt-get install blender` and python3 with numpy and Pillow. At 1024x512
# a panorama renders in about 20 seconds on two idle cores; 2048x1024
# takes about four times as long.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
shared="${SHARED:-$here/../../../shared}"
out="${1:?usage: build.sh OUT [HOME ...]}"
shift
samples="${SAMPLES:-12}"

# name seed corridor width: the seeds give 3 to 5 rooms (make_scene.py's
# --rooms 0), the corridor flag and the width are chosen here.
homes=(
  "h3501 3501 0 1024"
  "h3504c 3504 1 1024"
  "h3502 3502 0 2048"
  "h3506c 3506 1 1024"
)

command -v blender >/dev/null || { echo "build.sh: blender not found; apt-get install -y blender" >&2; exit 1; }
python3 -c "import numpy, PIL" 2>/dev/null || { echo "build.sh: python3 needs numpy and Pillow (pip install numpy pillow)" >&2; exit 1; }
[ -f "$shared/tools/blender/make_scene.py" ] || { echo "build.sh: no $shared/tools/blender/make_scene.py; set SHARED to the shared folder" >&2; exit 1; }
mkdir -p "$out/raw"

for spec in "${homes[@]}"; do
  read -r name seed corridor width <<<"$spec"
  if [ $# -gt 0 ] && [[ " $* " != *" $name "* ]]; then continue; fi
  raw="$out/raw/$name"
  if [ ! -f "$raw/scene.json" ]; then
    echo "== $name: rendering (seed $seed, corridor $corridor, ${width} wide)"
    rm -rf "$raw" "$raw.partial"
    blender -b -P "$shared/tools/blender/make_scene.py" -- --seed "$seed" --rooms 0 --corridor "$corridor" \
      --test-frac 0 --width "$width" --samples "$samples" --save-blend 0 --out "$raw.partial" >"$out/raw/$name.log" 2>&1
    mv "$raw.partial" "$raw"
  fi
  if [ ! -f "$out/$name/wide_pairs.txt" ]; then
    echo "== $name: capture effects and covisible pairs"
    rm -rf "$out/$name" "$out/$name.partial"
    python3 "$here/capture_effects.py" "$raw" "$out/$name.partial" --seed "$seed" >/dev/null
    python3 "$here/wide_pairs.py" "$raw" "$out/$name.partial"
    mv "$out/$name.partial" "$out/$name"
  fi
done

if [ ! -d "$out/zind_pair" ]; then
  cp -r "$shared/data/real/zind_pair" "$out/zind_pair"
fi
echo "== the set is in $out"
