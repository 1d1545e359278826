#!/usr/bin/env python3
"""Writes docker/grafana/shearcell.json, the Grafana dashboard of shearcelld's metrics
(server/daemon_metrics.h) and of the recording rules in docker/prometheus/rules.yml: an
overview of the daemon (runs, outcomes, queue, workers, speed, latency, storage, process) and
the physics of the runs picked in $run (mu*, nu and I with their error bands, strain, the
steady verdict). Generated so that every panel has the same shape; ctest checks that every
metric it names is one the daemon exposes or a rule records. Standard library only.

  python3 docker/grafana/make_dashboard.py [--out docker/grafana/shearcell.json]"""
import argparse
import json
import os

DATASOURCE = {"type": "prometheus", "uid": "${datasource}"}


def target(expr, legend, ref):
    return {"datasource": DATASOURCE, "expr": expr, "legendFormat": legend, "refId": ref}


def panel(pid, title, x, y, targets, unit="short", w=8, h=8, description="", overrides=None,
          kind="timeseries", decimals=None):
    p = {"id": pid, "type": kind, "title": title, "description": description,
         "datasource": DATASOURCE, "gridPos": {"x": x, "y": y, "w": w, "h": h},
         "targets": [target(e, l, chr(ord("A") + k)) for k, (e, l) in enumerate(targets)],
         "fieldConfig": {"defaults": {"unit": unit}, "overrides": overrides or []},
         "options": {"legend": {"displayMode": "list", "placement": "bottom"},
                     "tooltip": {"mode": "multi"}}}
    if decimals is not None:
        p["fieldConfig"]["defaults"]["decimals"] = decimals
    return p


def band(pid, title, metric, x, y, description):
    """value, and value +- error as dashed lines (an error band; absent while unknown)."""
    sel = '{run=~"$run"}'
    targets = [(f"{metric}{sel}", "{{name}} {{run}}"),
               (f"{metric}{sel} + on (instance, run) {metric}_error{sel}", "{{run}} + error"),
               (f"{metric}{sel} - on (instance, run) {metric}_error{sel}", "{{run}} - error")]
    overrides = [{"matcher": {"id": "byRegexp", "options": ".*[+-] error"},
                  "properties": [{"id": "custom.lineStyle", "value": {"fill": "dash", "dash": [6, 4]}},
                                 {"id": "custom.lineWidth", "value": 1}]}]
    return panel(pid, title, x, y, targets, unit="none", description=description,
                 overrides=overrides, decimals=4)


def dashboard():
    panels = [{"id": 100, "type": "row", "title": "Daemon", "collapsed": False,
               "gridPos": {"x": 0, "y": 0, "w": 24, "h": 1}}]
    panels += [
        panel(1, "Runs by state", 0, 1, [("sum by (state) (shearcell_runs)", "{{state}}")],
              description="Runs in the store, by state."),
        panel(2, "Finished runs per hour", 8, 1,
              [("shearcell:runs_finished:increase1h", "{{outcome}}")],
              description="Runs that ended in the last hour, by outcome (recording rule)."),
        panel(3, "Queue and workers", 16, 1,
              [("shearcell_queue_length", "queued"), ("shearcell_workers_busy", "busy"),
               ("shearcell_workers", "workers")],
              description="Runs waiting, executing, and the runs that may execute at once."),
        panel(4, "Worker utilisation", 0, 9, [("shearcell_worker_utilization_ratio", "{{instance}}")],
              unit="percentunit"),
        panel(5, "Time steps per second", 8, 9, [("shearcell:steps_per_second:sum", "{{instance}}")],
              description="All running runs together (recording rule)."),
        panel(6, "HTTP latency, 95th percentile", 16, 9,
              [("shearcell:http_request_duration_seconds:p95_5m", "{{route}}")], unit="s",
              description="By route, over 5 minutes (recording rule on the histogram)."),
        panel(7, "Storage free", 0, 17, [("shearcell:storage_free:ratio", "{{instance}}"),
                                         ("shearcell_storage_write_failing", "write failing")],
              unit="percentunit",
              description="Free space of the data root; at 0 runs wait PAUSED (StorageFull)."),
        panel(8, "CPU of the daemon", 8, 17, [("rate(process_cpu_seconds_total[5m])", "{{instance}}")],
              unit="percentunit", description="CPU seconds per second (1 = one core)."),
        panel(9, "Memory and descriptors", 16, 17,
              [("process_resident_memory_bytes", "resident"), ("process_open_fds", "open fds")],
              unit="bytes",
              overrides=[{"matcher": {"id": "byName", "options": "open fds"},
                          "properties": [{"id": "unit", "value": "short"},
                                         {"id": "custom.axisPlacement", "value": "right"}]}]),
    ]
    panels.append({"id": 101, "type": "row", "title": "Physics of the runs in $run",
                   "collapsed": False, "gridPos": {"x": 0, "y": 25, "w": 24, "h": 1}})
    panels += [
        band(10, "Effective friction mu*", "shearcell_run_friction", 0, 26,
             "mu* = S / P of the central layer over the steady part, with its error band."),
        band(11, "Solid fraction nu", "shearcell_run_solid_fraction", 8, 26,
             "nu of the central layer over the steady part, with its error band."),
        band(12, "Inertial number I", "shearcell_run_inertial_number", 16, 26,
             "I of the central layer over the steady part, with its error band."),
        panel(13, "Shear strain", 0, 34,
              [('shearcell_run_strain{run=~"$run"}', "{{name}} {{run}}"),
               ('shearcell_run_target_strain{run=~"$run"}', "{{run}} cap")]),
        panel(14, "Steady", 8, 34, [('shearcell_run_steady{run=~"$run"}', "{{name}} {{run}}")],
              description="1 while the steady-state monitor calls the run steady.", kind="state-timeline"),
        panel(15, "Steps per second", 16, 34,
              [('shearcell_run_steps_per_second{run=~"$run"}', "{{name}} {{run}}")]),
    ]
    return {
        "title": "shearcell",
        "uid": "shearcell",
        "description": "shearcelld: the daemon and the physics of its runs (docs/dashboards.md).",
        "tags": ["shearcell"],
        "timezone": "utc",
        "schemaVersion": 38,
        "version": 1,
        "refresh": "15s",
        "time": {"from": "now-6h", "to": "now"},
        "templating": {"list": [
            {"name": "datasource", "type": "datasource", "query": "prometheus", "label": "Prometheus"},
            {"name": "run", "type": "query", "datasource": DATASOURCE, "label": "Run",
             "query": {"query": "label_values(shearcell_run_info, run)", "refId": "run"},
             "definition": "label_values(shearcell_run_info, run)",
             "includeAll": True, "multi": True, "refresh": 2,
             "current": {"text": "All", "value": "$__all"}},
        ]},
        "panels": panels,
    }


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(here, "shearcell.json"))
    args = parser.parse_args()
    with open(args.out, "w") as f:
        json.dump(dashboard(), f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    main()
