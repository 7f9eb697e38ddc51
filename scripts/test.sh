#!/usr/bin/env bash
# Set up, lint (ruff) and run the test suite (tests needing ../shared/data skip cleanly when it is absent).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
python3 -m ruff check .
python3 -m ruff format --check .
python3 -m pytest -q -p no:cacheprovider "$@"
