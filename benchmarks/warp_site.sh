# Source on the GPU machine (`. benchmarks/warp_site.sh || exit`): MuJoCo Warp unpacked from the two parts
# that benchmarks/warp_parts.sh makes (build/warp0, build/warp1, carried by two calls) into build/warp_site,
# then put on PYTHONPATH. Under build/ (git-ignored) it stays while the machine is warm: unpacked once.
_site=$PWD/build/warp_site
if [ ! -d "$_site/warp" ]; then
  rm -rf "$_site.tmp" && mkdir -p "$_site.tmp" \
    && cat build/warp0/*.part00 build/warp1/*.part01 | xz -dc | tar -x -C "$_site.tmp" --no-same-owner \
    && mv "$_site.tmp" "$_site" \
    || { echo "warp_site.sh: cannot unpack build/warp0 + build/warp1 (make them with benchmarks/warp_parts.sh)" >&2
         rm -rf "$_site.tmp"; return 1; }
fi
export PYTHONPATH=$_site${PYTHONPATH:+:$PYTHONPATH}
