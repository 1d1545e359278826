# shearcelld on Kubernetes: one daemon, its data root on a PersistentVolumeClaim, REST and
# ZeroMQ behind a Service. Written on paper: no cluster was at hand to apply it
# (docs/scale-out.md). Before `kubectl apply -f docker/k8s/daemon.yaml`, the three Secrets it
# reads (docs/scale-out.md has the commands):
#   shearcell-token  key "token": the bearer token (SHEARCELL_TOKEN_FILE, not the command line)
#   shearcell-tls    a kubernetes.io/tls Secret: HTTPS for REST
#   shearcell-curve  keys "server.key" (`shearcell keygen`) and "authorized_keys" (clients' .pub)
# Beyond loopback shearcelld refuses clear text unless given --insecure; the pod network is
# shared with every other workload, so this manifest gives it TLS and CURVE instead.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: shearcell-data
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: daemon}
spec:
  accessModes: [ReadWriteOnce]  # one daemon writes the store (SQLite index + run directories)
  resources:
    requests:
      storage: 20Gi  # a choice, not a measurement: size it to the runs you keep
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: shearcelld
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: daemon}
spec:
  replicas: 1  # the data root belongs to one daemon: never two on the same volume
  strategy:
    type: Recreate  # the old pod lets go of the volume (and checkpoints its runs) first
  selector:
    matchLabels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: daemon}
  template:
    metadata:
      labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: daemon}
    spec:
      securityContext:
        runAsUser: 10001   # the image's user shearcell
        runAsGroup: 10001
        runAsNonRoot: true
        fsGroup: 10001     # so that the volume is writable by that user
      # SIGTERM: shearcelld checkpoints every running run before it exits (they resume at the
      # next start); give it the time to write them.
      terminationGracePeriodSeconds: 60
      containers:
        - name: shearcelld
          image: shearcell:latest  # docker/build.sh; push it to your registry and name it here
          imagePullPolicy: IfNotPresent
          # The image's entrypoint adds --bind 0.0.0.0 --data-root /data --http-port 7600.
          args:
            - --tls-cert=/run/secrets/shearcell-tls/tls.crt
            - --tls-key=/run/secrets/shearcell-tls/tls.key
            - --curve-secret-key=/run/secrets/shearcell-curve/server.key
            - --curve-authorized-keys=/run/secrets/shearcell-curve/authorized_keys
          env:
            - name: SHEARCELL_TOKEN_FILE
              value: /run/secrets/shearcell-token/token
          ports:
            - {name: http, containerPort: 7600}
            - {name: zmq-control, containerPort: 7601}
            - {name: zmq-data, containerPort: 7602}
            - {name: zmq-snapshot, containerPort: 7603}
          # /livez and /readyz need no token; /readyz answers 503 while the disk is full or
          # the daemon stops, which takes the pod out of the Service without restarting it.
          livenessProbe:
            httpGet: {path: /livez, port: http, scheme: HTTPS}
            periodSeconds: 30
            timeoutSeconds: 5
          readinessProbe:
            httpGet: {path: /readyz, port: http, scheme: HTTPS}
            periodSeconds: 10
            timeoutSeconds: 5
          # Requests and limits: see docs/scale-out.md, "Limits" (the daemon's own footprint is
          # not measured yet; each run takes numerics.threads of its cores).
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: token, mountPath: /run/secrets/shearcell-token, readOnly: true}
            - {name: tls, mountPath: /run/secrets/shearcell-tls, readOnly: true}
            - {name: curve, mountPath: /run/secrets/shearcell-curve, readOnly: true}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: shearcell-data}
        - name: token
          secret: {secretName: shearcell-token, defaultMode: 0400}
        - name: tls
          secret: {secretName: shearcell-tls, defaultMode: 0400}
        - name: curve
          secret: {secretName: shearcell-curve, defaultMode: 0400}
---
apiVersion: v1
kind: Service
metadata:
  name: shearcelld
  labels: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: daemon}
spec:
  selector: {app.kubernetes.io/name: shearcell, app.kubernetes.io/component: daemon}
  # The same numbers as the pod's: the daemon's hello lists its data and snapshot ports, and
  # the CLI connects to those on the host it reached (tcp://shearcelld:7601 for the control).
  ports:
    - {name: http, port: 7600, targetPort: http}                  # REST (HTTPS)
    - {name: zmq-control, port: 7601, targetPort: zmq-control}    # ZeroMQ ROUTER (CURVE)
    - {name: zmq-data, port: 7602, targetPort: zmq-data}          # ZeroMQ PUB (CURVE)
    - {name: zmq-snapshot, port: 7603, targetPort: zmq-snapshot}  # ZeroMQ snapshot (CURVE)
