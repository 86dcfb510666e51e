#!/usr/bin/env bash
# Builds hand_eye.cpp against Debian's libvisp-dev and rewrites hand_eye.json next to it from
# the committed motions.txt (regenerate that with write_motions.py first if the motions change).
# Only needed to regenerate the reference: the tests read the committed JSON.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=$(mktemp -d)
g++ -O2 -o "$out/hand_eye" "$here/hand_eye.cpp" $(pkg-config --cflags --libs visp)
"$out/hand_eye" "$here/motions.txt" "$here/hand_eye.json" > /dev/null
rm -rf "$out"
echo "$here/hand_eye.json"
