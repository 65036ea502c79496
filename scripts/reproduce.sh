#!/usr/bin/env bash
# Set up a fresh machine and run the main job: the whole DVC pipeline on the embedded defaults
# (params.yaml's profile, MLflow in ./mlflow.db). `bash scripts/reproduce.sh quick` runs the quick profile.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_latex.sh
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[pipeline]'
export PATH="$PWD/.venv/bin:$PATH"
if [ "${1:-}" = "quick" ]; then
    sed -i 's/^profile: .*/profile: quick/' params.yaml
fi
time dvc repro
dvc metrics show
