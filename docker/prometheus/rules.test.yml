# Unit tests of rules.yml: `promtool test rules rules.test.yml` (ctest PrometheusFiles.*).
# Each case feeds series as shearcelld exposes them and states which alerts fire.
rule_files:
  - rules.yml
evaluation_interval: 1m

tests:
  # A run that executes but stops stepping: stalled once 5 minutes show no step (and `for`
  # 1m has passed); a run that keeps stepping is not.
  - interval: 1m
    input_series:
      - series: 'shearcell_run_running{job="shearcelld",instance="d:7600",run="r-stuck",name="standard"}'
        values: "1x20"
      - series: 'shearcell_run_steps_total{job="shearcelld",instance="d:7600",run="r-stuck",name="standard"}'
        values: "0+1000x5 5000x15"
      - series: 'shearcell_run_running{job="shearcelld",instance="d:7600",run="r-ok",name="standard"}'
        values: "1x20"
      - series: 'shearcell_run_steps_total{job="shearcelld",instance="d:7600",run="r-ok",name="standard"}'
        values: "0+1000x20"
    alert_rule_test:
      - eval_time: 4m
        alertname: ShearcellRunStalled
        exp_alerts: []
      - eval_time: 12m
        alertname: ShearcellRunStalled
        exp_alerts:
          - exp_labels:
              severity: warning
              job: shearcelld
              instance: "d:7600"
              run: r-stuck
              name: standard
            exp_annotations:
              summary: "Run r-stuck (standard) has done no step for 5 minutes"
              description: "It is RUNNING but its step counter is still: a stuck worker, or a Slurm job that never started."

  # A failed run fires once its counter rises, and no longer 10 minutes later.
  - interval: 1m
    input_series:
      - series: 'shearcell_runs_finished_total{job="shearcelld",instance="d:7600",outcome="FAILED"}'
        values: "0 0 0 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1"
      - series: 'shearcell_runs_finished_total{job="shearcelld",instance="d:7600",outcome="SUCCEEDED"}'
        values: "0+1x20"
    alert_rule_test:
      - eval_time: 2m
        alertname: ShearcellRunFailed
        exp_alerts: []
      - eval_time: 5m
        alertname: ShearcellRunFailed
        exp_alerts:
          - exp_labels:
              severity: warning
              job: shearcelld
              instance: "d:7600"
              outcome: FAILED
            exp_annotations:
              summary: "A run failed on d:7600"
              description: "1 run(s) ended FAILED in the last 10 minutes; `shearcell list --state FAILED` and `shearcell logs RUN` say why."
      - eval_time: 19m
        alertname: ShearcellRunFailed
        exp_alerts: []

  # The daemon stops answering: down after a minute.
  - interval: 1m
    input_series:
      - series: 'up{job="shearcelld",instance="d:7600"}'
        values: "1 1 0 0 0 0"
    alert_rule_test:
      - eval_time: 2m
        alertname: ShearcellDaemonDown
        exp_alerts: []
      - eval_time: 4m
        alertname: ShearcellDaemonDown
        exp_alerts:
          - exp_labels:
              severity: critical
              job: shearcelld
              instance: "d:7600"
            exp_annotations:
              summary: "shearcelld d:7600 does not answer /metrics"
              description: "Prometheus could not scrape the daemon for a minute: it is down, or its port or token changed."

  # Free space falls below 5% and stays: nearly full after 5 minutes; a failing write: full.
  - interval: 1m
    input_series:
      - series: 'shearcell_storage_free_bytes{job="shearcelld",instance="d:7600"}'
        values: "100 100 4 4 4 4 4 4 4 4 0"
      - series: 'shearcell_storage_size_bytes{job="shearcelld",instance="d:7600"}'
        values: "100x10"
      - series: 'shearcell_storage_write_failing{job="shearcelld",instance="d:7600"}'
        values: "0 0 0 0 0 0 0 0 0 0 1"
    alert_rule_test:
      - eval_time: 5m
        alertname: ShearcellStorageNearlyFull
        exp_alerts: []
      - eval_time: 8m
        alertname: ShearcellStorageNearlyFull
        exp_alerts:
          - exp_labels:
              severity: warning
              job: shearcelld
              instance: "d:7600"
            exp_annotations:
              summary: "shearcelld's data root has less than 5% free"
              description: "4% free; at 0 runs wait PAUSED (StorageFull) until space returns."
      - eval_time: 10m
        alertname: ShearcellStorageFull
        exp_alerts:
          - exp_labels:
              severity: critical
              job: shearcelld
              instance: "d:7600"
            exp_annotations:
              summary: "shearcelld cannot write: no space left"
              description: "Runs wait PAUSED with StorageFull and /readyz answers 503 until space returns."
