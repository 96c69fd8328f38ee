# The teleop replicas: a StatefulSet, so each pod has a fixed ordinal (its pod index) and
# owns the robots the shard map gives it (docs/scaling.md): a stream or robot-keyed request
# for another replica's robot is refused naming the owner, so two pods never drive one
# robot, even for a client that bypasses the router (router.yaml), which hashes the same
# way. On SIGTERM every stream gets a final HOLD and closes, gRPC health turns NOT_SERVING,
# and the process exits well within terminationGracePeriodSeconds; the robot's controller
# reconnects when the pod (same ordinal, same robots) is back. A robot's latch and
# tracking state are per pod: a restarted pod starts them fresh.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: posebridge-teleop
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
spec:
  # = POSEBRIDGE_CLUSTER_REPLICAS below = the router's peers (deploy/check_k8s.py checks).
  # Changing it moves robots between replicas: see docs/scaling.md before resharding.
  replicas: 2
  serviceName: posebridge-teleop-pods
  # All pods at once (ordinals are identities, not a start order); updates one at a time.
  podManagementPolicy: Parallel
  updateStrategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 1}
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
  template:
    metadata:
      labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: posebridge
          image: posebridge
          args: ["serve"]
          env:
            - name: POSEBRIDGE_CONFIG
              value: /etc/posebridge/config.toml
            - name: POSEBRIDGE_CLUSTER_REPLICAS
              value: "2"
            # The pod index (the StatefulSet's own label, Kubernetes >= 1.28).
            - name: POSEBRIDGE_CLUSTER_ORDINAL
              valueFrom:
                fieldRef: {fieldPath: "metadata.labels['apps.kubernetes.io/pod-index']"}
          ports:
            - {name: http, containerPort: 8080}
            - {name: grpc, containerPort: 50051}
            - {name: teleop, containerPort: 50052}
            - {name: metrics, containerPort: 9102}
          # Liveness: the process answers HTTP (never depends on the models, so a slow
          # warm-up is not a restart loop). Readiness: the models are loaded and warm.
          # Both on the operations port: plain HTTP, no key (the service ports speak TLS).
          livenessProbe:
            httpGet: {path: /healthz, port: metrics}
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /healthz, port: metrics}
            periodSeconds: 2
            failureThreshold: 30
          readinessProbe:
            httpGet: {path: /readyz, port: metrics}
            periodSeconds: 5
            failureThreshold: 2
          resources:
            requests: {cpu: "2", memory: 512Mi}
            limits: {cpu: "2", memory: 1Gi}
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/posebridge, readOnly: true}
            - {name: keys, mountPath: /etc/posebridge/keys, readOnly: true}
            - {name: tls, mountPath: /etc/posebridge/tls, readOnly: true}
      securityContext:
        seccompProfile: {type: RuntimeDefault}
        # The Secrets' files are group-readable by the service's group.
        fsGroup: 10001
      volumes:
        - name: config
          configMap: {name: posebridge-config}
        # Mounted whole (no subPath), so updated Secrets reach the files and are reloaded.
        - name: keys
          secret: {secretName: posebridge-keys, defaultMode: 0440}
        - name: tls
          secret: {secretName: posebridge-tls, defaultMode: 0440}
