#!/usr/bin/env bash
# Create (or reuse) the separate virtual environment for the franka-sim integration test.
#
# franka-sim pins numpy==1.26.4 and mujoco<3.3, which clash with the workbench's numpy 2, so it lives in its own
# venv: $FRANKA_SIM_VENV, default <repo>/.venv-franka-sim. Idempotent: a venv whose stamp matches the pinned
# requirements is left alone; anything else is rebuilt from scratch. Quiet unless something fails.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${FRANKA_SIM_VENV:-$repo/.venv-franka-sim}"
python="${FRANKA_SIM_PYTHON:-python3}"
requirements="franka-sim==1.1.7 pylibfranka==0.21.3"
stamp="$venv/.workbench-stamp"

if [[ -f "$stamp" && "$(cat "$stamp")" == "$requirements" ]] \
   && "$venv/bin/python" -c "import franka_sim, pylibfranka" >/dev/null 2>&1; then
  exit 0
fi

rm -rf "$venv"
"$python" -m venv "$venv"
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
# shellcheck disable=SC2086  # word splitting of $requirements is intended
if ! "$venv/bin/python" -m pip install --quiet --disable-pip-version-check $requirements >"$log" 2>&1; then
  cat "$log" >&2
  echo "franka_sim_env.sh: pip install of $requirements into $venv failed" >&2
  exit 1
fi
"$venv/bin/python" -c "import franka_sim, pylibfranka" >"$log" 2>&1 || {
  cat "$log" >&2
  echo "franka_sim_env.sh: $venv was installed but franka_sim or pylibfranka does not import" >&2
  exit 1
}
echo "$requirements" >"$stamp"
