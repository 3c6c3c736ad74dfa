# `kubectl apply -k deploy/k8s` (add `namespace: NAME` here, or pass -n, to choose the namespace).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - service.yaml
  - statefulset.yaml
# The StatefulSet names the image actseg:0.1.0; to pull it from your registry instead:
# images:
#   - name: actseg
#     newName: REGISTRY/actseg
#     newTag: 0.1.0
