#!/usr/bin/env bash
# Installs rtrf-pipeline and what its tests need into the current Python.
# torch is pinned first: on the project's machines torch==2.13.0 is a local CPU build, while an
# unpinned torch would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q --disable-pip-version-check "torch==2.13.0"
python3 -m pip install -q --disable-pip-version-check -e ".[test,cluster]"
