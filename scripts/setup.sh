#!/usr/bin/env bash
# Sourced by scripts/test.sh and scripts/demo.sh: creates .venv (Python 3.11) in the repository if
# missing and installs the pinned dependencies and the package (editable, with the test extras)
# when pyproject.toml or the scripts changed. Sets ROOT, VENV and VPY.
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
cd "$ROOT"

VENV="$ROOT/.venv"
VPY="$VENV/bin/python"
STAMP="$VENV/.r2et-test-install.stamp"

export PIP_NO_INPUT=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_PROGRESS_BAR=off

log() { printf '[test.sh] %s\n' "$*" >&2; }
die() { log "error: $*"; exit 2; }

# --- virtual environment ------------------------------------------------------------------------
source "$ROOT/scripts/venv.sh"
ensure_venv "$VENV"

# --- dependencies (skipped when the stamp matches) ----------------------------------------------
want_stamp="$(cat pyproject.toml scripts/setup.sh scripts/venv.sh | sha256sum | cut -d' ' -f1)"
have_stamp="$(cat "$STAMP" 2>/dev/null || true)"

# The editable install must point at this checkout (a copied .venv would point elsewhere).
# -P keeps the current directory off sys.path so only the installed package can be found.
installed_here() {
    local where
    where="$("$VPY" -P -c 'import os, r2et_blender; print(os.path.dirname(os.path.realpath(r2et_blender.__file__)))' 2>/dev/null)" || return 1
    [ "$where" = "$(realpath "$ROOT/r2et_blender")" ]
}

if [ "$want_stamp" != "$have_stamp" ] || ! installed_here; then
    log "installing dependencies into $VENV (quiet; this can take a few minutes the first time)"
    rm -f "$STAMP"
    # Pinned torch first, so that no CUDA build of torch is pulled in by anything later.
    "$VPY" -m pip install -q "torch==2.13.0" "bpy==5.0.1" "numpy>=1.26,<2" </dev/null
    "$VPY" -m pip install -q -e ".[test,assets]" </dev/null
    installed_here || die "the editable install of r2et_blender does not point at $ROOT"
    printf '%s\n' "$want_stamp" >"$STAMP"
fi

