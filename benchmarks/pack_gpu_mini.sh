#!/usr/bin/env bash
# A smaller carry for short GPU leases: Warp, pydantic and moderngl unpacked and recompressed
# with xz (about 103 MiB, two calls of ~52 MiB instead of three), without usd-core (the USD
# rows then report an import failure). Run from the repo root after
# ../shared/gpu/prepare-wheels.sh (it reads .gpuwheels/part*/chunk.*). Writes .gpumini/p0, p1.
#
# There, two consecutive calls:
#   carry [.gpumini/p0]:       mkdir -p /tmp/gp && cp .gpumini/p0/* /tmp/gp/
#   carry [.gpumini/p1, .gl]:  cp .gpumini/p1/* /tmp/gp/ && mkdir -p /tmp/site &&
#                              cat /tmp/gp/mini.* | xz -d | tar xf - -C /tmp/site &&
#                              SKIP_INSTALL=1 QUICK=1 bash benchmarks/gpu_run.sh bench peaks particles pairs
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
grep -qx '/.gpumini/' .git/info/exclude 2>/dev/null || echo '/.gpumini/' >> .git/info/exclude
tmp=$(mktemp -d)
cat .gpuwheels/part*/chunk.* | tar xf - -C "$tmp"
mkdir -p "$tmp/site"
for w in "$tmp"/warp_lang-*.whl "$tmp"/pydantic*.whl "$tmp"/annotated_types-*.whl \
         "$tmp"/typing_inspection-*.whl "$tmp"/moderngl-*.whl "$tmp"/glcontext-*.whl; do
  (cd "$tmp/site" && python3 -m zipfile -e "$w" .)
done
rm -rf .gpumini && mkdir -p .gpumini/p0 .gpumini/p1
(cd "$tmp/site" && tar cf - .) | xz -T0 -6 | split -b 52M -d - "$tmp/mini."
mv "$tmp/mini.00" .gpumini/p0/ && mv "$tmp/mini.01" .gpumini/p1/
rm -rf "$tmp"
ls -la .gpumini/*
