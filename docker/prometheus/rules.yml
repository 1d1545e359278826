# Recording rules and alerts on shearcelld's /metrics (server/daemon_metrics.h names them).
# Checked by `promtool check rules` and unit-tested by `promtool test rules rules.test.yml`
# in ctest (PrometheusFiles.*).
groups:
  - name: shearcell-recording
    rules:
      - record: shearcell:steps_per_second:sum
        expr: sum without (instance) (shearcell_steps_per_second)
      - record: shearcell:runs_finished:increase1h
        expr: sum by (job, outcome) (increase(shearcell_runs_finished_total[1h]))
      - record: shearcell:http_request_duration_seconds:p95_5m
        expr: histogram_quantile(0.95, sum by (job, route, le) (rate(shearcell_http_request_duration_seconds_bucket[5m])))
      - record: shearcell:storage_free:ratio
        expr: shearcell_storage_free_bytes / shearcell_storage_size_bytes

  - name: shearcell-alerts
    rules:
      - alert: ShearcellDaemonDown
        expr: up{job="shearcelld"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "shearcelld {{ $labels.instance }} does not answer /metrics"
          description: "Prometheus could not scrape the daemon for a minute: it is down, or its port or token changed."
      - alert: ShearcellRunFailed
        expr: increase(shearcell_runs_finished_total{outcome="FAILED"}[10m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "A run failed on {{ $labels.instance }}"
          description: "{{ $value | humanize }} run(s) ended FAILED in the last 10 minutes; `shearcell list --state FAILED` and `shearcell logs RUN` say why."
      - alert: ShearcellRunStalled
        # Executing (not paused, not queued) and no time step for 5 minutes.
        expr: shearcell_run_running == 1 and on (instance, run) increase(shearcell_run_steps_total[5m]) == 0
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "Run {{ $labels.run }} ({{ $labels.name }}) has done no step for 5 minutes"
          description: "It is RUNNING but its step counter is still: a stuck worker, or a Slurm job that never started."
      - alert: ShearcellStorageNearlyFull
        expr: shearcell:storage_free:ratio < 0.05
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "shearcelld's data root has less than 5% free"
          description: "{{ $value | humanizePercentage }} free; at 0 runs wait PAUSED (StorageFull) until space returns."
      - alert: ShearcellStorageFull
        expr: shearcell_storage_write_failing == 1
        labels:
          severity: critical
        annotations:
          summary: "shearcelld cannot write: no space left"
          description: "Runs wait PAUSED with StorageFull and /readyz answers 503 until space returns."
