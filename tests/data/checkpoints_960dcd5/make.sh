#!/usr/bin/env bash
# How this folder was made: run from the root of a checkout of commit 960dcd5 (the last version with the
# position-keyed checkpoint layout), with this folder's three config files copied beside it:
#   bash make.sh OUT
# Each run is interrupted as the test describes by `--time-limit 1e-6` (one chunk, or a slice's end, per command)
# and resumed the same way; expected/ holds the tables of the same config run uninterrupted on the same machine.
set -euo pipefail
out=$1; here="$(cd "$(dirname "$0")" && pwd)"
mkdir -p "$out"
run() { python -m ddpg_jax.run "$@" --quiet --time-limit 1e-6 || [ $? -eq 130 ]; }  # 130: stopped by the time limit
for spec in "ddpg 3" "ddpg_pbt 2" "td3 0"; do
    set -- $spec; name=$1; resumes=$2
    cp "$here/$name.py" "$out/$name.py"
    run "$out/$name.py" --out "$out/$name"
    for _ in $(seq "$resumes"); do run --resume "$out/$name"; done
    python -m ddpg_jax.run "$out/$name.py" --out "$out/uninterrupted_$name" --quiet
    rm -f "$out/$name/.lock"  # the writer's lock file: it names a process of that machine
    mkdir -p "$out/$name/expected"
    for table in episodes eval losses hyperparameters pbt; do
        [ -f "$out/uninterrupted_$name/$table.csv" ] && cp "$out/uninterrupted_$name/$table.csv" "$out/$name/expected/"
    done
done
