#!/usr/bin/env bash
# MuJoCo Warp for the GPU machine: warp-lang's wheel (150 MB) is over the 64 MiB a device call carries, so
# it travels as two parts under build/ (git-ignored), carried by two calls. Less the CPU kernel compiler,
# examples and tests, xz -9e: 79 MB. Run here (needs pip's index); on the device
# `. benchmarks/warp_site.sh` unpacks the parts and puts Warp on PYTHONPATH.
set -euo pipefail
cd "$(dirname "$0")/.."
version=${WARP_VERSION:-1.18.0}  # what mujoco-mjx 3.17 pins
name="warp-$version-min.tar.xz"
py=${PYTHON:-$PWD/.venv/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$py" -m pip download -q "warp-lang==$version" --python-version 3.12 \
  --platform manylinux_2_28_x86_64 --only-binary=:all: --no-deps -d "$tmp"
mkdir "$tmp/x"
(cd "$tmp/x" && "$py" -m zipfile -e "$tmp"/warp_lang-*.whl . \
  && rm -rf warp/bin/warp-clang.so warp/examples warp/tests)
tar -C "$tmp/x" -c . | xz -9e -T2 > "$tmp/$name"
split -b 40000000 -d -a 2 "$tmp/$name" "$tmp/$name.part"
if [ -e "$tmp/$name.part02" ]; then echo "warp_parts.sh: more than two parts" >&2; exit 1; fi
rm -rf build/warp0 build/warp1
mkdir -p build/warp0 build/warp1
mv "$tmp/$name.part00" build/warp0/
mv "$tmp/$name.part01" build/warp1/
ls -l build/warp0 build/warp1
