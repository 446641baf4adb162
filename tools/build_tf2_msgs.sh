#!/usr/bin/env bash
# Build tools/tf2_msgs (tf2_msgs/msg/TFMessage only) into a virtual environment made of the PyPI ROS 2
# Jazzy wheels, so that the node's /tf_static output is tested here.  PyPI has no tf2_msgs wheel; on an
# apt ROS install the real package is used and this is never run.  Usage: build_tf2_msgs.sh VENV
# Needs cmake and a C/C++ compiler; takes ~10-20 s; installs ~1 MB into VENV (lib/ and site-packages).
set -euo pipefail
trap 'echo "error: tools/build_tf2_msgs.sh failed at line $LINENO" >&2' ERR
VENV=$(cd "$1" && pwd)
PY="$VENV/bin/python"
SRC=$(cd "$(dirname "$0")/tf2_msgs" && pwd)
for tool in cmake c++; do
  command -v "$tool" >/dev/null || { echo "error: building tf2_msgs needs $tool (Debian: apt-get install cmake g++)" >&2; exit 1; }
done
# The wheels' exported CMake targets name the include directories of the manylinux machine that built
# them (/opt/python/cp3XX-cp3XX/...); point them at this interpreter's Python and numpy headers.
inc=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
np_inc=$("$PY" -c 'import numpy; print(numpy.get_include())')
# (grep finds nothing once they are patched: a rebuild must not stop there)
{ grep -rlZ --include='*.cmake' '/opt/python/cp3' "$VENV/share" 2>/dev/null || true; } | xargs -0 -r sed -i -E \
  -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#$inc#g" \
  -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#$np_inc#g"
build=$(mktemp -d)
trap 'rm -rf "$build"' EXIT
export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH"
run() { "$@" >>"$build/log" 2>&1 || { tail -40 "$build/log" >&2; echo "error: tf2_msgs build failed: $*" >&2; exit 1; }; }
run cmake -S "$SRC" -B "$build" -DCMAKE_INSTALL_PREFIX="$VENV" -DCMAKE_PREFIX_PATH="$VENV" \
  -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release
run cmake --build "$build" -j 2
run cmake --install "$build"
"$PY" -c 'from tf2_msgs.msg import TFMessage; TFMessage()'
