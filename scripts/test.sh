#!/usr/bin/env bash
# The README's test command (Quickstart, line 2) and CI's (.ci/run calls this script): on a fresh machine of this
# kind (Debian, Python >= 3.11 with pip) it sets up everything the test suite needs, then runs it.
#   1. Debian's Chromium for the browser test (Playwright drives it; no `playwright install`), when missing;
#   2. the franka-sim virtual environment (.venv-franka-sim; franka-sim pins its own numpy);
#   3. the workbench with its test extras (pip install -e ".[test]");
#   4. single-threaded BLAS, then `python -m pytest` (extra arguments are passed to pytest).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if ! command -v chromium >/dev/null 2>&1; then
    sudo=""
    if [ "$(id -u)" -ne 0 ]; then
        sudo="sudo"
    fi
    echo "scripts/test.sh: installing Debian's chromium (apt-get)" >&2
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium >/dev/null
fi

bash .ci/franka_sim_env.sh

python -m pip install -q --disable-pip-version-check -e ".[test]"

export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec python -m pytest "$@"
