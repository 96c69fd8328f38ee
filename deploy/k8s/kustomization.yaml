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
  - teleop-deployment.yaml
  - teleop-service.yaml
  - pdb.yaml
  - servicemonitor.yaml
images:
  - name: posebridge
    newName: ghcr.io/posebridge/posebridge
    newTag: "0.1.0"
