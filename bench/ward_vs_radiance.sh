#!/usr/bin/env bash
# Ward route side by side with RADIANCE on the same pgII-like pab-opto files.
#
#   bench/ward_vs_radiance.sh [OUTDIR] [CASES...]
#
# Default OUTDIR /tmp/ward_bench, cases `frosted-glass redirecting-film` (the simulator's
# presets, 6 x ~82,000 and 25 x ~45,000 points; `iso` and `aniso` are the analytic Gaussian
# peaks). Inputs already in OUTDIR/CASE/files (e.g. RADIANCE's outputs of an earlier run on
# the same files) are used as they are when the steps leave out `generate`.
# WARD_STEPS picks the steps (default "generate goniod radiance score"), so RADIANCE's long
# single-threaded runs can be started first in the background:
#   WARD_STEPS="generate radiance" bench/ward_vs_radiance.sh /tmp/wb redirecting-film &
#   WARD_STEPS="goniod score" bench/ward_vs_radiance.sh /tmp/wb redirecting-film
#
# For each case: `goniod bench ward generate` writes the files (one measured component,
# because pabopto2bsdf takes one set per run); RADIANCE runs `pabopto2bsdf -n 2` then
# `bsdf2ttree -g 6` (rank 4 by itself on anisotropic data) and `bsdf2klems`; goniod runs
# `goniod fit ward` (tree at -g 6, rank 3 for isotropic and 4 for anisotropic cases, and
# Klems Full, in one run). Every step runs under /usr/bin/time -v for wall time and peak RSS;
# `goniod bench ward score` then scores every XML against the case's truth.
# Results: OUTDIR/results.txt (appended) and OUTDIR/CASE/scores.json (32 x 32 grid, the
# metric's default) and scores_256.json (256 x 256).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-/tmp/ward_bench}"; shift || true
cases=("${@:-frosted-glass redirecting-film}")
[ ${#cases[@]} -eq 1 ] && read -r -a cases <<<"${cases[0]}"
steps=" ${WARD_STEPS:-generate goniod radiance score} "
goniod="${GONIOD_BIN:-$here/target/release/goniod}"
venv="${GONIOD_RADIANCE_VENV:-$here/target/venv}"
rad="$venv/lib/python3.11/site-packages/pyradiance"
export PATH="$rad/bin:$PATH" RAYPATH=".:$rad/lib"
[ -x "$goniod" ] || (cd "$here" && cargo build --release --bin goniod)
mkdir -p "$out"
res="$out/results.txt"
has() { [[ "$steps" == *" $1 "* ]]; }
timed() { # name cmd... ; appends "name wall peak_kb" to results
  local name="$1"; shift
  /usr/bin/time -v -o "$out/$name.time" "$@"
  local wall rss
  wall=$(awk -F': ' '/Elapsed \(wall clock\)/{print $2}' "$out/$name.time")
  rss=$(awk -F': ' '/Maximum resident set size/{print $2}' "$out/$name.time")
  echo "$(date -u +%H:%M:%S) $name wall=$wall peak_rss_kb=$rss" | tee -a "$res"
}
for c in "${cases[@]}"; do
  d="$out/$c"; mkdir -p "$d"
  if has generate; then
    "$goniod" bench ward generate --case "$c" --dir "$d/files" | tee -a "$res"
  fi
  files=("$d"/files/*.txt)
  rank=3; case "$c" in aniso|redirecting-film) rank=4 ;; esac
  if has goniod; then
    timed "$c.goniod" "$goniod" fit ward "${files[@]}" --out "$d/goniod.xml" \
      --klems "$d/goniod_klems.xml" --rank "$rank" --resolution 6 \
      --summary "$d/goniod_summary.json"
  fi
  if has radiance; then
    timed "$c.radiance.pabopto2bsdf" sh -c "pabopto2bsdf -n 2 $(printf '%q ' "${files[@]}") > '$d/rad.sir'"
    timed "$c.radiance.bsdf2ttree" sh -c "bsdf2ttree -g 6 '$d/rad.sir' > '$d/radiance.xml'"
    timed "$c.radiance.bsdf2klems" sh -c "bsdf2klems '$d/rad.sir' > '$d/radiance_klems.xml'"
  fi
  if has score; then
    ls -l "$d"/*.xml | awk '{print $5, $9}' | tee -a "$res"
    xmls=()
    for x in goniod.xml radiance.xml goniod_klems.xml radiance_klems.xml; do
      [ -s "$d/$x" ] && xmls+=("$d/$x")
    done
    "$goniod" bench ward score --case "$c" "${xmls[@]}" | tee "$d/scores.json" >>"$res"
    # The default 32 x 32 grid under-samples a narrow beam bent toward the horizon (the film
    # at theta 60): the same metric on a 256 x 256 grid, where it is resolved.
    "$goniod" bench ward score --case "$c" --grid 256 "${xmls[@]}" | tee "$d/scores_256.json" >>"$res"
  fi
done
echo "results in $res"
