#!/usr/bin/env bash
# The test suite: makes .venv, installs the project with its test extras, runs pytest
# against real local Zenoh routers it starts itself. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/tools/venv.sh"
exec python -m pytest "$@"
