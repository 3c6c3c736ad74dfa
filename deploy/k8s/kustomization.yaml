# `kubectl apply -k deploy/k8s` (add `namespace: NAME` here, or pass -n, to choose the namespace).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - service.yaml
  - statefulset.yaml
