#!/bin/bash
# docker/prometheus/ as Prometheus reads it (issue 16): `promtool check config` of
# prometheus.yml (with a stand-in token file beside it, as a deployment has), `promtool check
# rules` of rules.yml, and `promtool test rules` of rules.test.yml (each alert fires on the
# series it is about, and not before its time). Exit 77 (SKIPPED) without promtool outside CI.
#   prometheus_files.sh SOURCE_DIR
set -euo pipefail
src=$1/docker/prometheus
if ! command -v promtool >/dev/null; then
  if [ "${CI:-}" = true ]; then echo "FAIL: CI, but promtool is missing (make test installs prometheus)"; exit 1; fi
  echo "SKIPPED: promtool missing (Debian: prometheus)"; exit 77
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cp "$src"/prometheus.yml "$src"/rules.yml "$src"/rules.test.yml "$work"/
echo "stand-in-token" > "$work"/shearcell-token
promtool check config "$work"/prometheus.yml
promtool check rules "$work"/rules.yml
(cd "$work" && promtool test rules rules.test.yml)
echo "PASS: config, rules and rule tests"
