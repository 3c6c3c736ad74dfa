# The actseg daemons as a StatefulSet: one shard per pod. Each pod keeps its streams' checkpoints on its own
# PersistentVolume, so a rescheduled pod comes back with the same name, the same DNS entry (via the headless
# Service "actseg") and the same state. The pods are the shard set of the rigs and subscribers, in order:
#   tcp://actseg-{0..2}.actseg.NAMESPACE.svc.cluster.local:5555        (replicas: 3; deploy/README.md, "Scaling")
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: actseg
  labels:
    app.kubernetes.io/name: actseg
    app.kubernetes.io/component: daemon
spec:
  serviceName: actseg
  # The number of shards; the clients' shard set names as many pods (scaling moves streams: deploy/README.md).
  replicas: 3
  # The shards are independent daemons: start and stop them together, not one after the other (a rig whose
  # stream hashes to actseg-2 should not wait for actseg-0 and actseg-1). Immutable: changing it on a running
  # StatefulSet needs `kubectl delete statefulset actseg --cascade=orphan` first (the pods and volumes stay).
  podManagementPolicy: Parallel
  # A shard's volume outlives its pod, also when the set scales down: its checkpoints come back with the pod
  # when it scales up again (the defaults, stated because the scaling procedure relies on them).
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: actseg
      app.kubernetes.io/component: daemon
  template:
    metadata:
      labels:
        app.kubernetes.io/name: actseg
        app.kubernetes.io/component: daemon
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9108"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: the daemon stops intake, drains for at most [shutdown] drain_timeout (10 s in the ConfigMap),
      # writes its final checkpoint and exits 0. 30 s leaves room for the checkpoint of many streams before the
      # kubelet's SIGKILL (the same budget as TimeoutStopSec in the systemd unit).
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Makes the state volume writable by the daemon's group.
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: actseg
          image: actseg:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's ENTRYPOINT is ["actseg", "serve"]; state_dir comes from the ConfigMap as well, the flag
          # makes the mount point explicit here.
          args: ["--config", "/etc/actseg/actseg.toml", "--state-dir", "/var/lib/actseg"]
          ports:
            - name: ingest
              containerPort: 5555
              protocol: TCP
            - name: publish
              containerPort: 5556
              protocol: TCP
            - name: control
              containerPort: 5557
              protocol: TCP
            - name: metrics
              containerPort: 9108
              protocol: TCP
          env:
            # numba caches compiled kernels here; the root filesystem is read-only, so this is an emptyDir.
            - name: NUMBA_CACHE_DIR
              value: /var/cache/actseg/numba
            - name: OMP_NUM_THREADS
              value: "1"
          # Requests equal to limits: Guaranteed QoS, so the CPU manager's static policy (where enabled) gives the
          # daemon two whole cores, and the latency targets assume two cores.
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          # The first start compiles the numba kernels before the event loop serves /metrics: allow up to 2 min.
          startupProbe:
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 2
            failureThreshold: 60
          # Ready once the metrics endpoint answers (the daemon starts it after binding its sockets and restoring
          # the checkpoints).
          readinessProbe:
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # The metrics endpoint runs on the daemon's event loop: if it stops answering for 30 s the loop is hung
          # (the same rule as the systemd watchdog) and the container is restarted from its checkpoints.
          livenessProbe:
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          volumeMounts:
            - name: config
              mountPath: /etc/actseg
              readOnly: true
            - name: state
              mountPath: /var/lib/actseg
            - name: numba-cache
              mountPath: /var/cache/actseg
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: actseg-config
        - name: numba-cache
          emptyDir:
            sizeLimit: 256Mi
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
  volumeClaimTemplates:
    - metadata:
        name: state
        labels:
          app.kubernetes.io/name: actseg
          app.kubernetes.io/component: daemon
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi
