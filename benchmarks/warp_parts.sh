#!/usr/bin/env bash
# MuJoCo Warp for the GPU machine: warp-lang's wheel (150 MB) is over the 64 MiB a device call carries, so
# it travels as two parts under build/ (git-ignored), carried by two calls. Less the CPU kernel compiler,
# examples and tests, xz -9e: 79 MB. Run here (needs pip's index); the device unpacks the parts with
#   cat build/warp0/*.part00 build/warp1/*.part01 | xz -dc | tar -x -C .warp_site --no-same-owner
set -eu
version=${WARP_VERSION:-1.18.0}  # what mujoco-mjx 3.17 pins
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"${PYTHON:-.venv/bin/python}" -m pip download -q "warp-lang==$version" --python-version 3.12 \
  --platform manylinux_2_28_x86_64 --only-binary=:all: --no-deps -d "$tmp"
mkdir "$tmp/x" && (cd "$tmp/x" && python3 -m zipfile -e "$tmp"/warp_lang-*.whl . \
  && rm -rf warp/bin/warp-clang.so warp/examples warp/tests)
tar -C "$tmp/x" -c . | xz -9e -T2 > "$tmp/warp_min.tar.xz"
split -b 40000000 -d -a 2 "$tmp/warp_min.tar.xz" "$tmp/warp118_min.tar.xz.part"
mkdir -p build/warp0 build/warp1
mv "$tmp/warp118_min.tar.xz.part00" build/warp0/ && mv "$tmp/warp118_min.tar.xz.part01" build/warp1/
test ! -e "$tmp/warp118_min.tar.xz.part02" || { echo "warp_parts.sh: more than two parts" >&2; exit 1; }
ls -l build/warp0 build/warp1
