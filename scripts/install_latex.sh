#!/usr/bin/env bash
# pdflatex with booktabs and graphicx from Debian's packages, if it is not there yet (needs root or sudo).
set -euo pipefail
if command -v pdflatex >/dev/null 2>&1; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    texlive-latex-base texlive-latex-recommended >/dev/null
