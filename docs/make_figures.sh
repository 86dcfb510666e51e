#!/usr/bin/env bash
# Regenerates the README's figures from the built-in scenarios, the atlas figures of docs/sweeps.md,
# the convergence page (docs/convergence.md) and the rig-calibration table.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$(mktemp -d)
omniservo run benhimane-hyperbolic --out "$out/bh" -q || true
cp "$out/bh/image.png" docs/figures/benhimane-hyperbolic-image.png
cp "$out/bh/pose_error.png" docs/figures/benhimane-hyperbolic-pose-error.png
omniservo run ibvs-sphere-parabolic --out "$out/sp" -q || true
cp "$out/sp/image.png" docs/figures/ibvs-sphere-parabolic-image.png
omniservo run comport-nonoverlapping-stereo --out "$out/st" -q || true
cp "$out/st/image.png" docs/figures/comport-stereo-image.png
cp "$out/st/ray_error.png" docs/figures/comport-stereo-ray-error.png
omniservo run comport-generalised-sphere --out "$out/gs" -q || true
cp "$out/gs/ray_error.png" docs/figures/comport-generalised-sphere-ray-error.png
omniservo run tahri-fisheye-general --out "$out/tg" -q || true
cp "$out/tg/image.png" docs/figures/tahri-fisheye-general-image.png
omniservo run comport-generalised-sphere-180 --out "$out/gs180" -q || true
cp "$out/gs180/ray_error.png" docs/figures/comport-generalised-sphere-180-ray-error.png
cp "$out/gs180/path3d.png" docs/figures/comport-generalised-sphere-180-path3d.png
# the atlas of a small sweep (docs/sweeps.md): 80 poses × 4 variants of ibvs-perspective
omniservo sweep ibvs-perspective --out "$out/sweep" --workers 0 --quiet \
    --set 'sweep.grid={translation_m=[0.05, 0.2], rotation_deg=[10, 60, 120, 150, 175], per_cell=8}' \
    --set sweep.seed=3 --set sweep.chunk=40 --set sweep.require_visible=true --set sweep.max_draws=100000 \
    --variant current-L= --variant 'desired-L=control.interaction="desired"' \
    --variant 'mean-L=control.interaction="mean"' --variant 'sphere=scheme="ibvs-sphere"'
omniservo atlas "$out/sweep" --out "$out/atlas"
cp "$out/atlas/share-vs-rotation.png" docs/figures/atlas-demo-share-vs-rotation.png
cp "$out/atlas/failures.png" docs/figures/atlas-demo-failures.png
# The convergence studies of docs/convergence.md (each within 15 min on 2 cores; their folders
# are kept in $RUNS when it is set, and a finished study there is not run again), their numbers
# in docs/convergence.md and the README, and their figures.
runs=${RUNS:-$out/runs}
for study in study-central-parabolic study-central-noise study-comport-rigs study-comport-three-camera-rig \
    study-panda-limits; do
    omniservo sweep "$study" --out "$runs/$study" --workers 2 --quiet
done
python docs/convergence_numbers.py --runs "$runs" --atlas "$out/conv" --page docs/convergence.md --page README.md
cp "$out/conv/study-central-parabolic/share-vs-rotation.png" docs/figures/convergence-central-parabolic-share-vs-rotation.png
cp "$out/conv/study-central-parabolic/failures-vs-rotation.png" docs/figures/convergence-central-parabolic-failures-vs-rotation.png
cp "$out/conv/study-central-noise/failures.png" docs/figures/convergence-central-noise-failures.png
cp "$out/conv/study-comport-rigs/share-vs-rotation.png" docs/figures/convergence-comport-rigs-share-vs-rotation.png
cp "$out/conv/study-panda-limits/share-vs-rotation.png" docs/figures/convergence-panda-limits-share-vs-rotation.png
rm -rf "$out"
# The table of docs/rig-calibration.md: Comport's stereo rig calibrated by Panda motions, then servoed.
python -m omniservo.calibration.comport_setup --page docs/rig-calibration.md
