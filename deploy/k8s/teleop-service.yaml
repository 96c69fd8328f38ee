# The teleop address clients use, posebridge-teleop:50052 (gRPC) and :8080 (robot-keyed
# REST, the operator's WebSocket), is the router (router.yaml): it sends each robot's
# requests to the replica that owns it (docs/scaling.md).
apiVersion: v1
kind: Service
metadata:
  name: posebridge-teleop
  labels: {app.kubernetes.io/name: posebridge-router}
spec:
  selector: {app.kubernetes.io/name: posebridge-router}
  ports:
    - {name: teleop, port: 50052, targetPort: teleop}
    - {name: http, port: 8080, targetPort: http}
---
# The StatefulSet's governing Service: a DNS name per pod, and the pods' metrics for the
# ServiceMonitor (the operations port).
apiVersion: v1
kind: Service
metadata:
  name: posebridge-teleop-pods
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
spec:
  clusterIP: None
  # Names exist while a pod starts, so the router's peers resolve before they are ready.
  publishNotReadyAddresses: true
  selector: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
  ports:
    - {name: teleop, port: 50052, targetPort: teleop}
    - {name: http, port: 8080, targetPort: http}
    - {name: metrics, port: 9102, targetPort: metrics}
---
# One Service per replica, the router's peers in ordinal order: a stable address for each
# ordinal (nginx resolves names once, at start; a pod's IP changes when it restarts, the
# Service's does not). One per StatefulSet replica (deploy/check_k8s.py checks).
apiVersion: v1
kind: Service
metadata:
  name: posebridge-teleop-0
  labels: {app.kubernetes.io/name: posebridge-router, app.kubernetes.io/component: peer}
spec:
  selector: {statefulset.kubernetes.io/pod-name: posebridge-teleop-0}
  ports:
    - {name: teleop, port: 50052, targetPort: teleop}
    - {name: http, port: 8080, targetPort: http}
    # Unary gRPC: StopAll through the router, and the replicas' fan-out to each other
    # ([cluster] peer_url, docs/scaling.md).
    - {name: grpc, port: 50051, targetPort: grpc}
---
apiVersion: v1
kind: Service
metadata:
  name: posebridge-teleop-1
  labels: {app.kubernetes.io/name: posebridge-router, app.kubernetes.io/component: peer}
spec:
  selector: {statefulset.kubernetes.io/pod-name: posebridge-teleop-1}
  ports:
    - {name: teleop, port: 50052, targetPort: teleop}
    - {name: http, port: 8080, targetPort: http}
    - {name: grpc, port: 50051, targetPort: grpc}
