#!/usr/bin/env bash
# The image's check (deploy/README.md, "The image"), also usable on any node with the factory installed: the
# built-in smoke job (four procedural objects) on a local Ray, merged into a dataset, then audited, including one
# shard regenerated and compared. About two minutes on two cores. Exits non-zero at the first step that fails.
set -euo pipefail
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
factory run --out "$work/smoke" --dataset "$work/dataset" --no-progress
factory audit "$work/dataset" --reproduce 1 --no-progress
echo "smoke: ok"
