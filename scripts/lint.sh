#!/usr/bin/env bash
# The linters CI runs before the suite: ruff with the rules pyproject.toml selects and mypy as
# pyproject.toml configures it. Needs .venv (bash scripts/setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
echo "[lint] ruff check ."
.venv/bin/ruff check .
echo "[lint] mypy (pyproject.toml: [tool.mypy])"
.venv/bin/mypy
