#!/usr/bin/env bash
# Sourced by scripts/setup.sh and scripts/stock_test.sh: ensure_venv DIR creates a Python 3.11
# virtual environment at DIR when it has none (bpy 5.0.1 supports only 3.11), from $PYTHON,
# python3.11 or python3, whichever is 3.11. The caller defines log and die.
ensure_venv() {
    local venv="$1" base="" cand
    if [ ! -x "$venv/bin/python" ]; then
        for cand in "${PYTHON:-}" python3.11 python3; do
            [ -n "$cand" ] || continue
            if command -v "$cand" >/dev/null 2>&1 &&
                "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
                base="$cand"
                break
            fi
        done
        [ -n "$base" ] || die "Python 3.11 is required (bpy 5.0.1 supports only 3.11); install python3.11 (with venv) or set PYTHON"
        log "creating $venv with $base"
        "$base" -m venv "$venv" </dev/null || die "could not create $venv (is the python3.11-venv package installed?)"
    fi
    "$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' ||
        die "$venv is not a Python 3.11 environment; remove it and rerun"
}
