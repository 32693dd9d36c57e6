#!/bin/sh
# Builds the seed corpus of every fuzz target under fuzz/corpus/<target>/ from the
# repository's own files: the model files in models/ and tests/data/bad_models/, and
# small valid files of every other format written by examples/seed.rs with softcap's
# own writers. Run from anywhere; the corpus is not committed.
set -eu
fuzz=$(cd "$(dirname "$0")" && pwd)
repo=$(dirname "$fuzz")
corpus="$fuzz/corpus"
mkdir -p "$corpus/model_toml"
cp "$repo"/models/*.toml "$repo"/tests/data/bad_models/*.toml "$corpus/model_toml/"
mkdir -p "$corpus/keypoint_map" "$corpus/openpose_json" "$corpus/trc"
cp "$repo"/models/keypoint_maps.toml "$corpus/keypoint_map/"
printf '%s' '{"version":1.3,"people":[{"person_id":[-1],"pose_keypoints_2d":[512.5,230.25,0.91,0,0,0,498,251,0.5]},{"pose_keypoints_2d":[10,20,0.3,11,21,0.2,12,22,1]}]}' \
    > "$corpus/openpose_json/two_people.json"
printf 'PathFileType\t4\t(X/Y/Z)\ta.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n60\t60\t2\t2\tm\t60\t0\t2\nFrame#\tTime\tNeck\t\t\tLHip\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n1\t0.0\t0.1\t1.4\t-0.2\t0.1\t0.9\t-0.1\n2\t0.0167\t0.1\t1.4\t-0.2\t\t\t\n' \
    > "$corpus/trc/two_markers.trc"
cargo run --quiet --release --manifest-path "$fuzz/Cargo.toml" \
    --target-dir "$repo/target" --example seed -- "$corpus"
for d in "$corpus"/*/; do
    largest=$(ls -S "$d" | head -1)
    printf '%-14s %3d files, largest %6d bytes\n' "$(basename "$d")" \
        "$(ls "$d" | wc -l)" "$(wc -c < "$d$largest")"
done
