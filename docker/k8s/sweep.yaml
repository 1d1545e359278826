# A sweep without the daemon: an Indexed Job whose pod N runs point N of the sweep file
# (`shearcell simulate SWEEP --index N --out ROOT/points/NNN`, as a Slurm array task of
# `shearcell sweep --emit-slurm-array` does), into ROOT/points/NNN on a shared volume; then
# sweep-collect.yaml builds the tables and fits (`shearcell sweep SWEEP --collect ROOT`).
# Written on paper: no cluster was at hand to apply it (docs/scale-out.md).
#   kubectl apply -f docker/k8s/sweep.yaml
#   kubectl wait --for=condition=complete job/shearcell-sweep-ig --timeout=24h
#   kubectl apply -f docker/k8s/sweep-collect.yaml
apiVersion: v1
kind: ConfigMap
metadata:
  name: shearcell-sweep-ig
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: sweep}
data:
  # The base scene inline (examples/standard.json), so that the ConfigMap is the whole input.
  # 8 points: the Job's completions below must be the number of points (the product of the
  # grid's lengths); `shearcell sweep ig.json --emit-slurm-array --out /tmp/x -o json` prints it.
  ig.json: |
    {
      "name": "ig",
      "base": {
        "schema": "shearcell/scene/v1",
        "name": "standard",
        "seed": 1,
        "grains": {"count": 1000, "polydispersity": 0.2},
        "cell": {"length": 40},
        "material": {"friction": 0.4, "restitution": 0.1, "kappa": 1e4},
        "control": {"pressure": 1, "inertial_number": 0.1},
        "preparation": {"kind": "loose"},
        "numerics": {"integrator": "gear3", "time_step": 0.01},
        "run": {"shear_strain": 40, "target_error": {"friction": 0.01}}
      },
      "grid": {"control.inertial_number": [0.005, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3]}
    }
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: shearcell-sweep-results
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: sweep}
spec:
  # The pods may run on different nodes and all write under ROOT: a ReadWriteMany class
  # (NFS, CephFS, a cloud file share), named here where the default class is not one. Some of
  # them (NFS) ignore fsGroup: the share must then be writable by uid 10001 itself.
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 10Gi  # a choice, not a measurement: size it to the sweep's outputs
---
apiVersion: batch/v1
kind: Job
metadata:
  name: shearcell-sweep-ig
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: sweep}
spec:
  completionMode: Indexed  # each pod gets JOB_COMPLETION_INDEX, 0 to completions-1
  completions: 8           # the sweep's points
  parallelism: 8           # at most this many points at once
  backoffLimit: 16         # a failed point is rerun from its start (its directory rewritten)
  template:
    metadata:
      labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: sweep}
    spec:
      restartPolicy: Never
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: point
          image: shearcell:latest  # docker/build.sh; push it to your registry and name it here
          imagePullPolicy: IfNotPresent
          # command replaces the image's entrypoint (the daemon); a shell expands the index.
          command:
            - /bin/sh
            - -c
            - >-
              out=/results/ig/points/$(printf %03d "$JOB_COMPLETION_INDEX");
              resume=; [ -f "$out/checkpoint.bin" ] && resume=--resume;
              exec shearcell simulate /etc/shearcell/sweep/ig.json
              --index "$JOB_COMPLETION_INDEX" --out "$out" --quiet $resume
          # One core per point: numerics.threads defaults to 1. Memory: docs/scale-out.md,
          # "Limits" (not measured yet, so not requested here).
          resources:
            requests: {cpu: "1"}
            limits: {cpu: "1"}
          volumeMounts:
            - {name: sweep, mountPath: /etc/shearcell/sweep, readOnly: true}
            - {name: results, mountPath: /results}
      volumes:
        - name: sweep
          configMap: {name: shearcell-sweep-ig}
        - name: results
          persistentVolumeClaim: {claimName: shearcell-sweep-results}
