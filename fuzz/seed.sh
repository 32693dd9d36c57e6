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
cargo run --quiet --release --manifest-path "$fuzz/Cargo.toml" \
    --target-dir "$repo/target" --example seed -- "$corpus"
for d in "$corpus"/*/; do
    largest=$(ls -S "$d" | head -1)
    printf '%-14s %3d files, largest %6d bytes\n' "$(basename "$d")" \
        "$(ls "$d" | wc -l)" "$(wc -c < "$d$largest")"
done
