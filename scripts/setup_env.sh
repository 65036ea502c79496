#!/usr/bin/env bash
# A fresh machine's setup, shared by test.sh and reproduce.sh: pdflatex (Debian's texlive) and the virtual
# environment .venv with the package installed editable with the extras given (e.g. `test,pipeline`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_latex.sh
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".[${1:?give the extras, e.g. test,pipeline}]"
