#!/usr/bin/env bash
# Set up a fresh machine for the tests: pdflatex (Debian's texlive, for the report test), a virtual
# environment with the test and pipeline extras; then lint and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh test,pipeline
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# no run of 6 or more identical lines (comments, docstrings, imports and signatures aside) in the package
.venv/bin/pylint --disable=all --enable=duplicate-code --min-similarity-lines=6 --score=n solvers problems suite
.venv/bin/python -m pytest -q
