#!/bin/bash
# Regenerates tests/fixtures/variants with the original MC-Stereo and checks
# that its float32 and float64 runs make every top-k pick alike on the crop
# (no near-tie that rounding decides). Python needs what
# convert/dump_reference.py needs.
#
#   convert/variant_fixtures.sh ORIGINAL_CHECKOUT MIDDLEBURY_MOTORCYCLE_DIR [PYTHON]
set -euo pipefail
repo=$1
data=$2
python=${3:-python3}
here=$(cd "$(dirname "$0")" && pwd)
out=$here/../tests/fixtures/variants
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
common=(--repo "$repo" --random-seed 40 --left "$data/im0.png" --right "$data/im1.png"
        --iters 17 --crop 150 300 64 96 --full-iters 0 16 --lean --threads 1)

variant() {
    local name=$1
    shift
    rm -rf "${out:?}/$name"
    "$python" "$here/dump_reference.py" "${common[@]}" "$@" --out "$out/$name"
    "$python" "$here/dump_reference.py" "${common[@]}" "$@" --out "$scratch/$name" --float64
    "$python" - "$out/$name" "$scratch/$name" <<'PY'
import glob, os, sys
import numpy as np
f32, f64 = sys.argv[1], sys.argv[2]
picks = sorted(glob.glob(os.path.join(f32, "*topk*.npy")))
differ = sum(int((np.load(p) != np.load(os.path.join(f64, os.path.basename(p)))).sum()) for p in picks)
gap = np.abs(np.load(os.path.join(f32, "disparity.npy")) - np.load(os.path.join(f64, "disparity.npy"))).max()
print(f"{os.path.basename(f32)}: {len(picks)} pick arrays, {differ} picks differ from float64, "
      f"output within {gap:.2e} px of float64")
sys.exit(1 if differ else 0)
PY
}

variant resnet-3 --feature_extractor resnet
variant convnext-2 --n_gru_layers 2
variant convnext-1 --n_gru_layers 1
variant resnet-2-h64 --feature_extractor resnet --n_gru_layers 2 --hidden_dims 128 64 128
