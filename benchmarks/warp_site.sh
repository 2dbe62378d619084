# Source on the GPU machine (`. benchmarks/warp_site.sh || exit`): MuJoCo Warp unpacked from the two parts
# that benchmarks/warp_parts.sh makes (build/warp0, build/warp1, carried by two calls) into build/warp_site,
# then put on PYTHONPATH. Under build/ (git-ignored) it stays while the machine is warm: unpacked once.
_warp_site=$PWD/build/warp_site
if [ ! -d "$_warp_site/warp" ]; then
  rm -rf "$_warp_site" "$_warp_site.tmp" && mkdir -p "$_warp_site.tmp"
  cat build/warp0/*.part00 build/warp1/*.part01 | xz -dc | tar -x -C "$_warp_site.tmp" --no-same-owner
  if [ -d "$_warp_site.tmp/warp" ] && python3 -c "import sys; sys.path.insert(0, '$_warp_site.tmp'); import warp" 2>/dev/null; then
    mv "$_warp_site.tmp" "$_warp_site"
  else
    echo "warp_site.sh: cannot unpack build/warp0 + build/warp1 (make them with benchmarks/warp_parts.sh)" >&2
    rm -rf "$_warp_site.tmp"; unset _warp_site; return 1
  fi
fi
case ":${PYTHONPATH:-}:" in *":$_warp_site:"*) ;; *) export PYTHONPATH=$_warp_site${PYTHONPATH:+:$PYTHONPATH} ;; esac
unset _warp_site
