#!/usr/bin/env bash
# Benchmark: the full-length campaign of every shipped sample, with 2 worker processes and
# then on a local Dask cluster (tests/test_batch_samples.py runs shortened copies instead).
# Tables in results/campaign-pool/ and results/campaign-dask/ (campaign.csv, campaign.html).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
sessions=()
for folder in sample_data/*/session/; do
  [ -f "$folder/session.toml" ] && sessions+=("$folder")
done
[ ${#sessions[@]} -gt 0 ] || { echo "no sample sessions in sample_data/" >&2; exit 2; }
time "$PY" -m pipeline batch "${sessions[@]}" --workers 2 --out results/campaign-pool
time "$PY" -m pipeline batch "${sessions[@]}" --workers 2 --scheduler local --out results/campaign-dask
