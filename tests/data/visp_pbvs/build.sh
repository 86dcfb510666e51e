#!/usr/bin/env bash
# Builds pbvs_twist.cpp against Debian's libvisp-dev and rewrites pbvs_twist.json next to it.
# Only needed to regenerate the reference: the tests read the committed JSON.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=$(mktemp -d)
g++ -O2 -o "$out/pbvs_twist" "$here/pbvs_twist.cpp" $(pkg-config --cflags --libs visp)
"$out/pbvs_twist" > "$here/pbvs_twist.json"
rm -rf "$out"
echo "$here/pbvs_twist.json"
