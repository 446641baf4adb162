#!/usr/bin/env bash
# Set-up and entry points (see README):
#   ./dev.sh demo    the paper's calibration example end to end, on the shipped contacts
#   ./dev.sh test    the whole test suite
#   ./dev.sh bench   the benchmark tables (long)
# Each creates or reuses the virtual environment (.venv, or $BAYES_CAD_VENV), installs the
# pinned requirements when requirements.lock changed, and reinstalls this package when its files changed.
set -euo pipefail
cd "$(dirname "$0")"
VENV="${BAYES_CAD_VENV:-.venv}"
PY="${PYTHON:-python3}"

package_hash() {
  # every file the package install takes (setup.py: the package, config, msg_examples, launch, resource),
  # and the pinned requirements: a new numba invalidates the kernels' cache (warmed after the install)
  find bayes_cad_ros config msg_examples launch resource setup.py setup.cfg pyproject.toml package.xml LICENSE \
       requirements.lock \
       -type f -not -path '*/__pycache__/*' -not -name '*.pyc' -print0 2>/dev/null \
    | sort -z | xargs -0 sha256sum | sha256sum | cut -c1-16
}

ensure_venv() {
  if [ ! -x "$VENV/bin/python" ]; then
    if ! "$PY" -m venv "$VENV" 2>/dev/null; then
      # Debian ships venv/ensurepip separately
      if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv python3-pip >/dev/null
        rm -rf "$VENV"; "$PY" -m venv "$VENV"
      else
        echo "error: '$PY -m venv' failed; install python3-venv (Debian: sudo apt-get install python3-venv)" >&2
        exit 1
      fi
    fi
  fi
  local stamp="$VENV/.requirements-$(sha256sum requirements.lock | cut -c1-16)"
  if [ ! -f "$stamp" ]; then
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q -r requirements.lock
    rm -f "$VENV"/.requirements-*; touch "$stamp"
  fi
  # test-only dependencies (requirements-test.lock: real URDFs, an independent FK): `./dev.sh test` alone
  if [ "$cmd" = test ]; then
    local test_stamp="$VENV/.test-requirements-$(sha256sum requirements-test.lock | cut -c1-16)"
    if [ ! -f "$test_stamp" ]; then
      "$VENV/bin/python" -m pip install -q --no-deps -r requirements-test.lock
      rm -f "$VENV"/.test-requirements-*; touch "$test_stamp"
    fi
  fi
  # tf2_msgs has no PyPI wheel: build its TFMessage from tools/tf2_msgs so /tf_static is tested
  local tf_stamp="$VENV/.tf2_msgs-$(cat tools/build_tf2_msgs.sh tools/tf2_msgs/CMakeLists.txt tools/tf2_msgs/package.xml tools/tf2_msgs/msg/*.msg requirements.lock | sha256sum | cut -c1-16)"
  if [ ! -f "$tf_stamp" ]; then
    if ! command -v cmake >/dev/null || ! command -v c++ >/dev/null; then
      if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq cmake g++ >/dev/null
      fi
    fi
    if tools/build_tf2_msgs.sh "$VENV"; then
      rm -f "$VENV"/.tf2_msgs-*; touch "$tf_stamp"
    elif [ "$cmd" = test ]; then
      exit 1                      # the suite tests /tf_static: it needs tf2_msgs
    else
      echo "warning: tf2_msgs not built: the node will not publish /tf_static" >&2
    fi
  fi
  # non-editable: `pip install -e` would not install data files (config, msg_examples).
  # Reinstalled only when what it installs changed: a reinstall rewrites every file, and numba's
  # on-disk cache of the compiled kernels is keyed on the files' times (~10 s to compile again)
  local pkg_stamp="$VENV/.package-$(package_hash)"
  if [ ! -f "$pkg_stamp" ] || ! "$VENV/bin/python" -I -c "import bayes_cad_ros" 2>/dev/null; then
    "$VENV/bin/python" -m pip install -q --no-deps --force-reinstall . >/dev/null
    # compile the installed copy's numba kernels into their on-disk cache now, not in the first solve
    # that uses them (-I: import the installed package, not this source tree or $PYTHONPATH's)
    rm -f "$VENV"/.package-*
    if "$VENV/bin/python" -I -c "from bayes_cad_ros.core import warmup; print(f'kernels compiled in {warmup.warm():.0f} s (once per install)')"; then
      touch "$pkg_stamp"
    else                          # no stamp: the next run installs and tries again
      echo "warning: the compiled kernels did not build; the first solve that uses them compiles them" >&2
    fi
  fi
  export AMENT_PREFIX_PATH="$(cd "$VENV" && pwd)${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
}

cmd="${1:-}"; shift || true
case "$cmd" in
  demo)  ensure_venv; exec "$VENV/bin/bayes-cad" demo "$@" ;;
  test)  ensure_venv; exec "$VENV/bin/python" -m pytest test "$@" ;;
  bench) ensure_venv; exec "$VENV/bin/bayes-cad" bench "$@" ;;
  *) echo "usage: $0 demo|test|bench [args...]" >&2; exit 2 ;;
esac
