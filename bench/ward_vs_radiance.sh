#!/usr/bin/env bash
# Ward route side by side with RADIANCE on the same synthetic pab-opto files.
#
#   bench/ward_vs_radiance.sh [OUTDIR] [CASES...]     (default /tmp/ward_bench, cases iso aniso)
#
# For each case: `goniod bench ward generate` writes the files; RADIANCE runs
# `pabopto2bsdf -n 2` then `bsdf2ttree -g 6` and `bsdf2klems`; goniod runs `goniod fit ward`
# (tree at -g 6 and Klems Full in one run). Every step runs under /usr/bin/time -v for wall
# time and peak RSS; `goniod bench ward score` then scores every XML against the case's truth.
# Results: OUTDIR/results.txt (and the JSON files beside it).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-/tmp/ward_bench}"; shift || true
cases=("${@:-iso aniso}")
[ ${#cases[@]} -eq 1 ] && read -r -a cases <<<"${cases[0]}"
goniod="$here/target/release/goniod"
venv="${GONIOD_RADIANCE_VENV:-$here/target/venv}"
rad="$venv/lib/python3.11/site-packages/pyradiance"
export PATH="$rad/bin:$PATH" RAYPATH=".:$rad/lib"
[ -x "$goniod" ] || (cd "$here" && cargo build --release)
mkdir -p "$out"
res="$out/results.txt"
: >"$res"
timed() { # name cmd... ; appends "name wall_s peak_kb" to results
  local name="$1"; shift
  /usr/bin/time -v -o "$out/$name.time" "$@"
  local wall rss
  wall=$(awk -F': ' '/Elapsed \(wall clock\)/{print $2}' "$out/$name.time")
  rss=$(awk -F': ' '/Maximum resident set size/{print $2}' "$out/$name.time")
  echo "$name wall=$wall peak_rss_kb=$rss" | tee -a "$res"
}
for c in "${cases[@]}"; do
  d="$out/$c"; mkdir -p "$d"
  "$goniod" bench ward generate --case "$c" --dir "$d/files" | tee -a "$res"
  files=("$d"/files/*.txt)
  rank=3; [ "$c" = aniso ] && rank=4
  timed "$c.goniod" "$goniod" fit ward "${files[@]}" --out "$d/goniod.xml" --klems "$d/goniod_klems.xml" \
    --rank "$rank" --resolution 6 --summary "$d/goniod_summary.json"
  timed "$c.radiance.pabopto2bsdf" sh -c "pabopto2bsdf -n 2 $(printf '%q ' "${files[@]}") > '$d/rad.sir'"
  timed "$c.radiance.bsdf2ttree" sh -c "bsdf2ttree -g 6 '$d/rad.sir' > '$d/radiance.xml'"
  timed "$c.radiance.bsdf2klems" sh -c "bsdf2klems '$d/rad.sir' > '$d/radiance_klems.xml'"
  ls -l "$d"/*.xml | awk '{print $5, $9}' | tee -a "$res"
  "$goniod" bench ward score --case "$c" "$d/goniod.xml" "$d/radiance.xml" "$d/goniod_klems.xml" \
    "$d/radiance_klems.xml" | tee "$d/scores.json" >>"$res"
done
echo "results in $res"
