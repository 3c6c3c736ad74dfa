# Headless Service: gives the StatefulSet's pods stable DNS names (actseg-0.actseg.NAMESPACE.svc) instead of a
# load-balanced virtual IP. Streams are stateful (each lives in one daemon, with its checkpoints on that pod's
# volume), so a rig must keep talking to the same pod, and ZeroMQ connections are long-lived anyway: a virtual IP
# would only hide which pod holds a stream.
apiVersion: v1
kind: Service
metadata:
  name: actseg
  labels:
    app.kubernetes.io/name: actseg
    app.kubernetes.io/component: daemon
  annotations:
    # For Prometheus setups that discover scrape targets through Services (the pods carry the same annotations).
    prometheus.io/scrape: "true"
    prometheus.io/port: "9108"
    prometheus.io/path: /metrics
spec:
  clusterIP: None
  # Keep each pod's DNS record while it is not ready (starting, restoring checkpoints, or missing a readiness
  # probe under load): ZeroMQ clients reconnect to the name by themselves and the daemon refuses frames until it
  # has restored its state, so hiding the name would only turn a short wait into resolution errors.
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: actseg
    app.kubernetes.io/component: daemon
  ports:
    - name: ingest
      port: 5555
      targetPort: ingest
      protocol: TCP
    - name: publish
      port: 5556
      targetPort: publish
      protocol: TCP
    - name: control
      port: 5557
      targetPort: control
      protocol: TCP
    - name: metrics
      port: 9108
      targetPort: metrics
      protocol: TCP
