#!/usr/bin/env bash
# Regenerates the README's figures from the built-in scenarios, and the rig-calibration table.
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
rm -rf "$out"
# The table of docs/rig-calibration.md: Comport's stereo rig calibrated by Panda motions, then servoed.
python -m omniservo.calibration.comport_setup --page docs/rig-calibration.md
