# Prometheus scraping one shearcelld (docs/dashboards.md). Checked by `promtool check config`
# in ctest (PrometheusFiles.*). shearcell-token, beside this file, holds a read-scope token of
# the daemon (--tokens-file: "read <token> prometheus"); drop `authorization` for a daemon
# without tokens.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - rules.yml

scrape_configs:
  - job_name: shearcelld
    metrics_path: /metrics
    authorization:
      type: Bearer
      credentials_file: shearcell-token  # beside this file (relative paths are)
    # With --tls-cert on the daemon: scheme: https and tls_config.ca_file.
    static_configs:
      - targets: ["127.0.0.1:7600"]
