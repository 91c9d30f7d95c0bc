#!/usr/bin/env bash
# The add-on in a stock Blender:  bash scripts/stock_test.sh
#
# Creates a second virtual environment (default .venv-stock in the repository, or
# $R2ET_STOCK_VENV) holding ONLY the bpy 5.0.1 wheel and what pip pulls in with it (numpy,
# requests, cython, zstandard and their own dependencies: no torch, scipy, trimesh, libigl, tqdm),
# builds the extension zip as the README says (python -m r2et_blender.build_extension --out DIR,
# with that environment's Python), and runs scripts/stock_user_path.py there in a hermetic
# BLENDER_USER_RESOURCES: the zip installed with extensions.package_install_files, then R²ET on the
# numpy backend, the readout, a balance slider, a batch, save and reopen. Exit code: 0 when the
# whole path passed. scripts/test.sh runs this after the full pytest suite (so .ci/run does too).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
cd "$ROOT"
SVENV="${R2ET_STOCK_VENV:-$ROOT/.venv-stock}"
SPY="$SVENV/bin/python"
STAMP="$SVENV/.r2et-stock.stamp"
export PIP_NO_INPUT=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_PROGRESS_BAR=off

log() { printf '[stock_test.sh] %s\n' "$*" >&2; }
die() { log "error: $*"; exit 2; }

source "$ROOT/scripts/venv.sh"
ensure_venv "$SVENV"
want_stamp="$(sha256sum "$ROOT/scripts/stock_test.sh" | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$want_stamp" ]; then
    log "installing bpy==5.0.1 alone into $SVENV (quiet)"
    rm -f "$STAMP"
    "$SPY" -m pip install -q "bpy==5.0.1" </dev/null
    printf '%s\n' "$want_stamp" >"$STAMP"
fi
# Nothing beyond the wheel and its own requirements may be installed there.
extra="$("$SPY" -m pip list --format=freeze 2>/dev/null | grep -iE '^(torch|scipy|trimesh|libigl|tqdm|matplotlib|pytest|r2et-blender)==' || true)"
[ -z "$extra" ] || die "$SVENV is not a stock environment: $extra (remove it and rerun)"

TMP_ROOT="$(mktemp -d "${TMPDIR:-/tmp}/r2et-stock.XXXXXX")"
trap 'rm -rf "$TMP_ROOT"' EXIT
mkdir -p "$TMP_ROOT/blender" "$TMP_ROOT/cache" "$TMP_ROOT/dist"
export BLENDER_USER_RESOURCES="$TMP_ROOT/blender" XDG_CACHE_HOME="$TMP_ROOT/cache"
export PYTHONDONTWRITEBYTECODE=1 OMP_NUM_THREADS=1

start=$(date +%s.%N)
zip="$("$SPY" -m r2et_blender.build_extension --out "$TMP_ROOT/dist" </dev/null | tail -n 1)"
[ -f "$zip" ] || die "the extension build wrote no zip"
log "built $(basename "$zip") ($(du -k "$zip" | cut -f1) KiB)"
# -P: the repository is not on sys.path, so only the installed extension can be imported.
(cd "$TMP_ROOT" && "$SPY" -P "$ROOT/scripts/stock_user_path.py" "$zip" "$ROOT" </dev/null)
log "stock Blender user path passed in $(printf '%.1f' "$(echo "$(date +%s.%N) - $start" | bc)") s"
