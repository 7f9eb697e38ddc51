#!/usr/bin/env bash
# Set up, render the embedded example capture and run the whole pipeline on it (about 15 min on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
rtrf-pipeline demo --out "${1:-rtrf-demo}"
