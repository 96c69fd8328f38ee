# kubectl apply -k deploy/k8s
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: posebridge
labels:
  - pairs:
      app.kubernetes.io/part-of: posebridge
    includeSelectors: false
resources:
  - namespace.yaml
  - configmap.yaml
  - keys-secret.yaml
  - networkpolicy.yaml
  - api-deployment.yaml
  - api-service.yaml
  - api-hpa.yaml
  - teleop-statefulset.yaml
  - teleop-service.yaml
  - router.yaml
  - pdb.yaml
  - servicemonitor.yaml
# The router's nginx configuration; routing.conf, grpc.conf and rest.conf are also what
# tests/it/replicas.rs runs a real nginx with.
configMapGenerator:
  - name: posebridge-router
    files:
      - router/nginx.conf
      - router/routing.conf
      - router/grpc.conf
      - router/rest.conf
      - router/stop_all.conf
images:
  - name: posebridge
    newName: ghcr.io/posebridge/posebridge
    newTag: "0.1.0"
