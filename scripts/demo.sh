#!/usr/bin/env bash
# The embedded default on a fresh machine:  bash scripts/demo.sh [--out DIR] [demo options]
#
# Installs everything (as scripts/test.sh does), then retargets the project's demo motion from a
# slim bundled character onto a bulky one, writing out/demo/demo.blend, demo.glb and
# demo_contact_sheet.png (source beside result); with R²ET weights also before_after.png and
# balance_sweep.png (--readme-images docs/images copies those two for the README).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
exec "$VPY" -m r2et_blender demo "$@"
