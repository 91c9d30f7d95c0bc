#!/usr/bin/env bash
# The test command for a fresh machine:  bash scripts/test.sh [PYTEST ARGS...]
#
# Creates .venv (Python 3.11) in the repository if missing, installs the pinned dependencies and
# the package (editable, with the test extras) when pyproject.toml or this script changed, then
# runs pytest in a hermetic environment. Run without arguments (the full suite, as .ci/run does) it
# runs pytest on two worker processes (pytest-xdist, whole test files per worker; each worker has
# its own Blender user folder and cache, see tests/conftest.py; R2ET_TEST_WORKERS=N sets the
# count, 0 runs in this process as targeted runs do) and then runs scripts/stock_test.sh too: the built extension zip in a second environment with only the
# bpy wheel (a stock Blender). R2ET_STOCK=1 runs that check after a targeted run as well,
# R2ET_STOCK=0 never. Exit code: pytest's when it failed, else the stock check's.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"

# --- hermetic test environment ------------------------------------------------------------------
TMP_ROOT="$(mktemp -d "${TMPDIR:-/tmp}/r2et-test.XXXXXX")"
trap 'rm -rf "$TMP_ROOT"' EXIT
mkdir -p "$TMP_ROOT/blender" "$TMP_ROOT/cache"
export OMP_NUM_THREADS=1
export BLENDER_USER_RESOURCES="$TMP_ROOT/blender"
export XDG_CACHE_HOME="$TMP_ROOT/cache"
export PYTHONDONTWRITEBYTECODE=1

workers="${R2ET_TEST_WORKERS:-}"
if [ -z "$workers" ]; then
    workers=$([ "$#" -eq 0 ] && echo 2 || echo 0)
fi
xdist=()
if [ "$workers" -gt 0 ]; then
    xdist=(-n "$workers" --dist loadfile)
fi

set +e
"$VPY" -m pytest -q "${xdist[@]}" "$@" </dev/null
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    log "error: pytest collected no tests (exit code 5)"
fi
stock="${R2ET_STOCK:-}"
if [ -z "$stock" ]; then
    stock=$([ "$#" -eq 0 ] && echo 1 || echo 0)
fi
if [ "$stock" = "1" ]; then
    set +e
    bash "$ROOT/scripts/stock_test.sh" </dev/null
    src=$?
    set -e
    [ "$src" -eq 0 ] || log "error: the stock Blender check failed (exit code $src)"
    [ "$rc" -ne 0 ] || rc=$src
fi
exit "$rc"
