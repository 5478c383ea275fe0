#!/bin/sh
# The runs behind docs/experiment.md, in the order the page cites them (seed 0, 2 processes).
# Usage: docs/experiment/runs.sh OUT_DIR [NAME ...]   (only the runs NAME; sbc on PATH, with the sim
# extra: pip install 'sbc-cli[sim]'). Every run prints its wall time into OUT_DIR/wall.txt;
# python docs/experiment/tables.py OUT_DIR prints the page's tables.
set -eu
out=${1:?usage: runs.sh OUT_DIR [NAME ...]}
shift
only=" $* "
mkdir -p "$out"
run() {
    name=$1; shift
    if [ "$only" != "  " ] && [ "${only#* $name }" = "$only" ]; then return 0; fi
    start=$(date +%s)
    sbc experiment -o "$out/$name" --jobs 2 --seed 0 --force "$@" >"$out/$name.txt"
    echo "$name: $(( $(date +%s) - start )) s wall: sbc experiment $*" | tee -a "$out/wall.txt"
}
# the headline: the full size on the quadrotor, and the same on the first-order drone
run rotorpy --dynamics rotorpy --lookahead 2
run first-order --lookahead 2
# reality worse than assumed: correlated errors, errors beyond the bounds (20 tracks on the quadrotor)
run corr-rotorpy --dynamics rotorpy --levels 1.5 --tracks 20 --laps 1 --sweep noise_corr_s=0,0.5,2
run viol-rotorpy --dynamics rotorpy --levels 1.5 --tracks 20 --laps 1 --noise-corr-s 0.5 \
    --sweep bound_violations=0,0.1,0.2,0.4 --bound-excess 1
run corr-first-order --levels 1.5 --tracks 30 --laps 1 --sweep noise_corr_s=0,0.5,2
run viol-first-order --levels 1.5 --tracks 30 --laps 1 --noise-corr-s 0.5 \
    --sweep bound_violations=0,0.1,0.2,0.4 --bound-excess 1
# the filter told the moving estimate's speed as a disturbance bound (dw)
run dw-first-order --levels 1.5 --tracks 30 --laps 1 --noise-corr-s 0.5 --methods nominal,sbc-uncertainty \
    --sweep noise_ball_mps=0,0.5,1,2
run dw2-first-order --levels 1.5 --tracks 30 --laps 1 --noise-corr-s 2 --methods nominal,sbc-uncertainty \
    --sweep noise_ball_mps=0,0.5,1,2
run dw-rotorpy --dynamics rotorpy --levels 1.5 --tracks 20 --laps 1 --noise-corr-s 0.5 \
    --methods nominal,sbc-uncertainty --sweep noise_ball_mps=0,0.5,1,2
run excess-first-order --levels 1.5 --tracks 30 --laps 1 --noise-corr-s 0.5 --bound-violations 0.2 \
    --sweep bound_excess=0.5,1,2
run spherical-rotorpy --dynamics rotorpy --noise spherical --levels 0,1,1.5 --tracks 10 --laps 1
run spherical-first-order --noise spherical --levels 0,1,1.5 --tracks 10 --laps 1
# the paper's hard cases, with the look-ahead
for track in sharp pole dense; do
    run "$track-rotorpy" --dynamics rotorpy --track "$track" --levels 0,1 --tracks 10 --laps 1 --lookahead 2
    run "$track-first-order" --track "$track" --levels 0,1 --tracks 10 --laps 1 --lookahead 2
done
run pole-gamma-rotorpy --dynamics rotorpy --track pole --levels 0 --tracks 10 --laps 1 --sweep gamma=2,5,10
# the second policy
run corner-rotorpy --dynamics rotorpy --policy corner --levels 0,1,1.5 --tracks 10 --laps 1 --lookahead 2
run corner-first-order --policy corner --levels 0,1,1.5 --tracks 10 --laps 1 --lookahead 2
# gamma
run gamma-rotorpy --dynamics rotorpy --levels 1.5 --tracks 10 --laps 1 --sweep gamma=2,5,10,20
run gamma-first-order --levels 1.5 --sweep gamma=2,5,10,20
