#!/usr/bin/env bash
# Set up a fresh Debian machine: headless-rendering libraries and .venv/.
# Idempotent: a second run only checks what is there.
set -euo pipefail
cd "$(dirname "$0")/.."

DEB_PKGS=(libegl1 libgl1-mesa-dri libosmesa6)
missing=()
for p in "${DEB_PKGS[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing ${missing[*]} (headless MuJoCo rendering)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "setup: not root, cannot install ${missing[*]}; run: sudo apt-get install ${missing[*]}" >&2
    echo "setup: continuing; rendering tasks (robosuite, pointmaze) will fail until then" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
# constraints.txt pins every dependency (torch 2.13.0 CPU build, mujoco < 3.10, numpy < 2)
if ! .venv/bin/python -c "import latentnn, torch, robosuite, gymnasium_robotics, pytest" >/dev/null 2>&1 \
   || [ pyproject.toml -nt .venv/.installed ] || [ constraints.txt -nt .venv/.installed ]; then
  echo "setup: installing Python packages into .venv (pinned by constraints.txt)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[sim,dev]"
  touch .venv/.installed
fi
echo "setup: ready ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
