#!/usr/bin/env bash
# The main job: set up, then run the whole pipeline on every shipped sample session.
# Results land in sample_data/<sample>/session/results/ (report.html, recording.rrd, ...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
status=0
for toml in sample_data/*/session.toml sample_data/*/session/session.toml; do
  [ -f "$toml" ] || continue
  session=$(dirname "$toml")
  echo "== python -m pipeline run $session"
  .venv/bin/python -m pipeline run "$session" || status=$?
done
exit $status
