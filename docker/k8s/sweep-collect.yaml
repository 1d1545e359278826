# After sweep.yaml's Job has completed: the tables and fits of the sweep
# (`shearcell sweep SWEEP --collect ROOT`: ROOT/results.csv and results.md from each
# ROOT/points/NNN/summary.json). Written on paper, as sweep.yaml.
apiVersion: batch/v1
kind: Job
metadata:
  name: shearcell-sweep-ig-collect
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: sweep}
spec:
  backoffLimit: 2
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
        - name: collect
          image: shearcell:latest
          imagePullPolicy: IfNotPresent
          command: [shearcell, sweep, /etc/shearcell/sweep/ig.json, --collect, /results/ig]
          volumeMounts:
            - {name: sweep, mountPath: /etc/shearcell/sweep, readOnly: true}
            - {name: results, mountPath: /results}
      volumes:
        - name: sweep
          configMap: {name: shearcell-sweep-ig}
        - name: results
          persistentVolumeClaim: {claimName: shearcell-sweep-results}
