#!/usr/bin/env bash
# Reproduce the learned reference entries of leaderboard/longcomp-synth (the MTR variants,
# 3 seeds each, closed and open world) on a 2-core CPU machine.
#
#   bash leaderboard/reproduce_longcomp_synth.sh [WORK]
#
# WORK (default: work) receives the regenerated longcomp-synth v1 database and feature store,
# one run folder per (setting, method, seed), and the agent-centric caches. The two settings run
# side by side, one CPU thread each; every run trains one epoch of the cpu preset (the
# ~2.5M-parameter model, 128 map pieces, 32 neighbours, batch 32). A run folder that is already
# complete is resumed, so an interrupted script can be started again.
set -euo pipefail
WORK=${WORK:-${1:-work}}
LONGCOMP=${LONGCOMP:-longcomp}
mkdir -p "$WORK"

[ -f "$WORK/db/dataset_summary.pkl" ] || $LONGCOMP synth --scenarios 1500 --seed 0 --out "$WORK/db" --workers 2
[ -f "$WORK/features/characterize.json" ] || $LONGCOMP characterize "$WORK/db" --out "$WORK/features" --workers 2

lane() {
    local setting=$1
    for method in mtr mtr_aux mtr_tmn mtr_both; do
        local kind=plain
        case $method in mtr_tmn|mtr_both) kind=contexts ;; esac
        for seed in 0 1 2; do
            local run="$WORK/runs/$setting-$method-s$seed"
            # The gating's contexts are refit on the setting's train split with fixed seeds: the
            # same model for every seed and variant, so it is fitted once and copied.
            if [ "$kind" = contexts ] && [ -f "$WORK/contexts-$setting/done.json" ] && [ ! -d "$run/contexts" ]; then
                mkdir -p "$run" && cp -r "$WORK/contexts-$setting" "$run/contexts"
            fi
            OMP_NUM_THREADS=1 $LONGCOMP train --model "$method" --setting "$setting" --dataset longcomp-synth \
                --db "$WORK/db" --features "$WORK/features" --preset cpu --epochs 1 --seed "$seed" \
                --cache-dir "$WORK/cache-$kind" --out "$run"
            if [ "$kind" = contexts ] && [ ! -d "$WORK/contexts-$setting" ]; then
                cp -r "$run/contexts" "$WORK/contexts-$setting"
            fi
        done
    done
}

lane closed_world > "$WORK/closed_world.log" 2>&1 &
closed=$!
lane open_world > "$WORK/open_world.log" 2>&1 &
open=$!
wait $closed
wait $open
echo "runs finished: $WORK/runs"
