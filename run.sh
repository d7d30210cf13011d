#!/usr/bin/env bash
# The main job on an embedded default: starts a local Zenoh router, the shaper and one
# process per device for the 'outdoor-straight' scenario, prints the warning timeline
# and writes the report and plots to ./runs/. Extra arguments go to 'v2p run'.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/tools/venv.sh"
if [ "$#" -eq 0 ]; then
  set -- outdoor-straight
fi
exec v2p run "$@"
