# Who can reach which port (docs/security.md): the service ports only from pods labelled
# posebridge.io/client=true (operator stations, robot bridges, the ingress controller, the
# router), in any namespace, the teleop port on teleop pods only (policy posebridge-teleop:
# API pods drive no robots); the operations port (metrics, probes; plain HTTP) only from
# the monitoring namespace (kubelet probes come from the node and are not subject to
# NetworkPolicy).
# posebridge opens no connections but one: a teleop replica fans StopAll out to the other
# replicas' unary port (policy posebridge-teleop); all other egress is denied.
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
    - from:
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: monitoring}
      ports:
        - {protocol: TCP, port: 9102}
  egress: []
---
# The teleop port, on the teleop replicas only. Reached through the router, or directly (a
# replica refuses another's robots, so a direct client cannot make two pods drive one).
# And StopAll between the replicas: each reaches the others' unary port (by the per-pod
# Services' names, so DNS too), docs/scaling.md.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: posebridge-teleop
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
  policyTypes: [Ingress, Egress]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels: {posebridge.io/client: "true"}
      ports:
        - {protocol: TCP, port: 50052}
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
      ports:
        - {protocol: TCP, port: 50051}
  egress:
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
      ports:
        - {protocol: TCP, port: 50051}
    - to:
        - namespaceSelector: {}
          podSelector:
            matchLabels: {k8s-app: kube-dns}
      ports:
        - {protocol: UDP, port: 53}
        - {protocol: TCP, port: 53}
---
# The router: clients in, the teleop replicas and DNS out.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: posebridge-router
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: posebridge-router, app.kubernetes.io/component: router}
  policyTypes: [Ingress, Egress]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels: {posebridge.io/client: "true"}
      ports:
        - {protocol: TCP, port: 8080}
        - {protocol: TCP, port: 50052}
  egress:
    - to:
        - podSelector:
            matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
      ports:
        - {protocol: TCP, port: 8080}
        - {protocol: TCP, port: 50052}
        # StopAll (stop_all.conf).
        - {protocol: TCP, port: 50051}
    - to:
        - namespaceSelector: {}
          podSelector:
            matchLabels: {k8s-app: kube-dns}
      ports:
        - {protocol: UDP, port: 53}
        - {protocol: TCP, port: 53}
