#!/usr/bin/env bash
# The tuning worlds of docs/localization.md and the README's trust table (no table's world): simulated
# datasets plus their hashing-encoder semantic maps, ready for benchmarks/confidence_analysis.py.
#
#   benchmarks/tuning_worlds.sh OUT_DIR [MAPS_DIR]
#
# MAPS_DIR holds nav2_bringup's depot.yaml/.pgm and warehouse.yaml/.pgm (ros-navigation/navigation2,
# nav2_bringup/maps, Apache-2.0); default ../shared/data/real/maps. Then, for example:
#
#   python benchmarks/confidence_analysis.py OUT_DIR/depot81 OUT_DIR/depot81_map_hash OUT_DIR/obs_depot81 \
#       6 2 VARIANTS.json 2 --encoder hashing
#
# groc74 is a store of 20 test trajectories with a MiniLM map (groc74_map, about 2 min to build), for
# `vlmgloc evaluate` at the tables' 20 x 5 (100 runs in about 4 min on 2 cores):
#
#   vlmgloc evaluate OUT_DIR/groc74 --methods vlmgloc --no-paper --semantic-map OUT_DIR/groc74_map \
#       --no-plots --no-tune-fcs --out EVAL_OUT [--config VARIANT.yaml]
set -euo pipefail
out=${1:?usage: tuning_worlds.sh OUT_DIR [MAPS_DIR]}
maps=${2:-../shared/data/real/maps}
mkdir -p "$out"
printf 'camera:\n  hfov_deg: 70.0\n' > "$out/cam70.yaml"
printf 'camera:\n  hfov_deg: 70.0\nframe_rate_hz: 20.0\n' > "$out/cam70_20hz.yaml"
world() {  # NAME then simulate's arguments; SIM_CONFIG (default cam70.yaml) the simulator's settings
  local name=$1; shift
  [ -d "$out/$name" ] || vlmgloc simulate "$@" --months-later --config "$out/${SIM_CONFIG:-cam70.yaml}" \
    --out "$out/$name" --quiet
  mkdir -p "$out/obs_$name"
}
world lab71 --domain lab --seed 71 --trajectories 6
world lab71k --domain lab --seed 71 --trajectories 4 --kidnap
world lab73 --domain lab --seed 73 --trajectories 20  # enough runs to see the lab's early claims on a look-alike cubicle
world groc72 --domain grocery --seed 72 --trajectories 6
world groc72k --domain grocery --seed 72 --trajectories 4 --kidnap
world depot81 --domain lab --floorplan "$maps/depot.yaml" --seed 81 --trajectories 6
world ware82 --domain grocery --floorplan "$maps/warehouse.yaml" --seed 82 --trajectories 6
world groc74 --domain grocery --seed 74 --trajectories 20  # 100 runs per row at 5 seeds: one run is 1 point
SIM_CONFIG=cam70_20hz.yaml world lab71h --domain lab --seed 71 --trajectories 6  # lab71's world, 20 Hz scans and frames
for name in lab71 lab73 groc72 depot81 ware82 lab71h; do  # a kidnap set shares its world's map (same seed)
  [ -d "$out/${name}_map_hash" ] || vlmgloc build-map "$out/$name" --encoder hashing --out "$out/${name}_map_hash" --no-progress
done
[ -d "$out/groc74_map" ] || vlmgloc build-map "$out/groc74" --out "$out/groc74_map" --no-progress
