# Who can reach which port (docs/security.md): the service ports only from pods labelled
# posebridge.io/client=true (operator stations, robot bridges, the ingress controller), in
# any namespace; the operations port (metrics, probes; plain HTTP) only from the monitoring
# namespace (kubelet probes come from the node and are not subject to NetworkPolicy).
# posebridge itself opens no connections: all egress is denied.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: posebridge
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: posebridge}
  policyTypes: [Ingress, Egress]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels: {posebridge.io/client: "true"}
      ports:
        - {protocol: TCP, port: 8080}
        - {protocol: TCP, port: 50051}
        - {protocol: TCP, port: 50052}
    - from:
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: monitoring}
      ports:
        - {protocol: TCP, port: 9102}
  egress: []
