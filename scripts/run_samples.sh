#!/usr/bin/env bash
# The main job: set up, then run the whole pipeline on every shipped sample session.
# Results land in sample_data/<session>/results/ (report.html, recording.rrd, ...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
status=0
for session in sample_data/*/; do
  [ -f "$session/session.toml" ] || continue
  echo "== python -m pipeline run $session"
  .venv/bin/python -m pipeline run "$session" || status=$?
done
exit $status
