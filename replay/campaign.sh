#!/usr/bin/env bash
# Records a small friction campaign on the simulated rig into the folder given as argument:
#   3 speeds x 2 loads (intake pressure) x 2 oil/coolant temperatures, on two strip-down
#   stages (full engine, no_pistons), each stage one recording driven by a `sim.schedule`;
#   the simulated journal-bearing friction table of each stage; a turbocharger bearing-friction
#   sweep and its P_f table.
#
#   replay/campaign.sh OUTDIR
#
# OUTDIR/full/demo-NNNN.mcap, OUTDIR/no_pistons/demo-NNNN.mcap   the stage recordings
# OUTDIR/bearings-full.csv, OUTDIR/bearings-no_pistons.csv        one row per hold
# OUTDIR/turbo-sweep.jsonl, OUTDIR/turbo-truth.jsonl              turbo bench samples, truth
# OUTDIR/turbo-table.csv                                          P_f over speed per oil T
# OUTDIR/*.log                                                    what each command said
#
# Re-process a stage with `frictiond replay OUTDIR/full/*.mcap --results -`; every point of
# the recording's config carries `points.stage` (set here per stage). Simulated time runs as
# fast as the machine allows: 6 simulated minutes per stage (in parallel), 4 of the turbo bench.
set -euo pipefail

out=${1:?usage: replay/campaign.sh OUTDIR}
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
"$bin" turbo-sim --config "$root/config/turbo.toml" --out "$out/turbo-sweep.jsonl" \
    --truth "$out/turbo-truth.jsonl" 2>"$out/turbo.log"
"$bin" turbo --config "$root/config/turbo.toml" "$out/turbo-sweep.jsonl" \
    --table "$out/turbo-table.csv" --points "$out/turbo-points.jsonl" 2>>"$out/turbo.log"
for pid in "${pids[@]}"; do
    wait "$pid"
done
echo "campaign in $out: ${#steps[@]} holds per stage, ${duration} s simulated per stage"
ls -l "$out" "$out/full" "$out/no_pistons"
