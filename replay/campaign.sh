#!/usr/bin/env bash
# Records a small friction campaign on the simulated rig into the folder given as argument and
# evaluates it with the campaign commands:
#   3 speeds x 2 loads (intake pressure) x 2 oil/coolant temperatures, on two strip-down
#   stages (full engine, no_pistons), each stage one recording driven by a `sim.schedule`;
#   the simulated journal-bearing friction table of each stage; a turbocharger bearing-friction
#   sweep; then `map` per stage, `breakdown`, `report` and `turbo` with their pictures.
#
#   replay/campaign.sh OUTDIR [PICTURES]
#
# With PICTURES (the README's: replay/pictures), one picture of each kind is copied there as SVG.
#
# OUTDIR/full/demo-NNNN.mcap, OUTDIR/no_pistons/demo-NNNN.mcap   the stage recordings
# OUTDIR/bearings-full.csv, OUTDIR/bearings-no_pistons.csv        one row per hold
# OUTDIR/turbo-sweep.mcap, OUTDIR/turbo-truth.jsonl               turbo bench recording, truth
# OUTDIR/turbo-table.csv, OUTDIR/turbo/*.svg|png                  P_f over speed per oil T
# OUTDIR/map-STAGE/map.csv and *.svg|png                          the friction map per stage
# OUTDIR/breakdown/breakdown.csv and *.svg|png                    the strip-down breakdown
# OUTDIR/report.html, OUTDIR/report/*.svg|png                     the report and its pictures
# OUTDIR/*.log                                                    what each command said
#
# Re-process a stage with `frictiond replay OUTDIR/full/*.mcap --results -`; every point of
# the recording's config carries `points.stage` (set here per stage). Simulated time runs as
# fast as the machine allows: 6 simulated minutes per stage (in parallel), 4 of the turbo bench.
set -euo pipefail

out=${1:?usage: replay/campaign.sh OUTDIR [PICTURES]}
pictures=${2:-}
root=$(cd "$(dirname "$0")/.." && pwd)
bin=${FRICTIOND:-${CARGO_TARGET_DIR:-$root/target}/release/frictiond}
if [ ! -x "$bin" ]; then
    (cd "$root" && cargo build --release)
fi
mkdir -p "$out"

hold_s=25.0   # long enough for [steady] (50 cycles) and [points] (100 cycles) at 1000 rpm
ramp_s=4.0
temp_ramp_s=20.0
steps=()
duration=0
for temp in 70.0 90.0; do
    for intake in 1.5 2.5; do
        for speed in 1000.0 2000.0 3000.0; do
            ramp=$ramp_s
            if [ ${#steps[@]} -eq 0 ]; then
                ramp=0.0
            elif [ ${#steps[@]} -eq 6 ]; then
                ramp=$temp_ramp_s
            fi
            steps+=("{speed_rpm = $speed, intake_pressure_bar = $intake, oil_temperature_c = $temp, coolant_temperature_c = $temp, hold_s = $hold_s, ramp_s = $ramp}")
            duration=$(awk -v d="$duration" -v r="$ramp" -v h="$hold_s" 'BEGIN { print d + r + h }')
        done
    done
done
schedule="[$(IFS=,; echo "${steps[*]}")]"

pids=()
for stage in full no_pistons; do
    rm -rf "${out:?}/$stage"
    mkdir -p "$out/$stage"
    "$bin" demo --fast --duration-s "$duration" --record-dir "$out/$stage" \
        --set "sim.schedule=$schedule" \
        --set "sim.oil_temperature_c=70.0" --set "sim.coolant_temperature_c=70.0" \
        --set "sim.stage=\"$stage\"" --set "points.stage=\"$stage\"" \
        --bearings-csv "$out/bearings-$stage.csv" >"$out/$stage.log" 2>&1 &
    pids+=($!)
done
"$bin" turbo-sim --config "$root/config/turbo.toml" --out "$out/turbo-sweep.mcap" \
    --truth "$out/turbo-truth.jsonl" 2>"$out/turbo.log"
mkdir -p "$out/turbo"
"$bin" turbo "$out/turbo-sweep.mcap" --table "$out/turbo-table.csv" \
    --points "$out/turbo-points.jsonl" --pictures "$out/turbo" 2>>"$out/turbo.log"
for pid in "${pids[@]}"; do
    wait "$pid" || { tail -20 "$out"/*.log >&2; echo "error: a stage recording failed" >&2; exit 1; }
done
echo "campaign in $out: ${#steps[@]} holds per stage, ${duration} s simulated per stage"

# The evaluation: a map per stage, the breakdown against the bearing tables, the report.
for stage in full no_pistons; do
    "$bin" map "$out/$stage"/*.mcap --out "$out/map-$stage" 2>"$out/map-$stage.log"
done
split=(--full "$out/map-full/map.csv" --stage0 "$out/map-no_pistons/map.csv"
       --bearings-full "$out/bearings-full.csv" --bearings-stage0 "$out/bearings-no_pistons.csv")
"$bin" breakdown "${split[@]}" --out "$out/breakdown" 2>"$out/breakdown.log"
"$bin" report "$out"/full/*.mcap "$out"/no_pistons/*.mcap "${split[@]}" \
    --out "$out/report.html" --pictures "$out/report" 2>"$out/report.log"
ls -l "$out" "$out/full" "$out/no_pistons"

if [ -n "$pictures" ]; then
    # The first of each kind: a heat map, FMEP over speed, the breakdown's bars and lines, the
    # turbocharger's P_f over speed, the report's FMEP trend, averaged pressure, p-V loops and
    # camshaft drive torque.
    mkdir -p "$pictures"
    for pattern in map-full/heatmap-full-90C map-full/fmep-speed-full 'breakdown/breakdown-bars-90C-*' \
                   'breakdown/breakdown-lines-90C-*' turbo/turbo-friction-power 'report/trend-*' \
                   'report/*-p-theta' 'report/*-p-v' 'report/*-cam-torque'; do
        f=$(ls "$out"/$pattern.svg | head -1)
        cp "$f" "$pictures/$(basename "$f")"
    done
    ls -l "$pictures"
fi
