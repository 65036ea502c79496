#!/usr/bin/env bash
# Set up a fresh machine and run the main job: the whole DVC pipeline on the embedded defaults
# (params.yaml's profile, MLflow in ./mlflow.db). `bash scripts/reproduce.sh quick` runs the quick profile.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh pipeline
export PATH="$PWD/.venv/bin:$PATH"
if [ "${1:-}" = "quick" ]; then
    sed -i 's/^profile: .*/profile: quick/' params.yaml
fi
time dvc repro
dvc metrics show
