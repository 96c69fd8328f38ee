# The teleop stream: long-lived, one robot per stream. On SIGTERM every stream gets a
# final HOLD and closes, gRPC health turns NOT_SERVING (so no new streams land here), and
# the process exits well within terminationGracePeriodSeconds. Controllers reconnect to
# another replica.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: posebridge-teleop
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
  strategy:
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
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
          ports:
            - {name: http, containerPort: 8080}
            - {name: grpc, containerPort: 50051}
            - {name: teleop, containerPort: 50052}
          # Liveness: the process answers HTTP (never depends on the models, so a slow
          # warm-up is not a restart loop). Readiness: the models are loaded and warm.
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 2
            failureThreshold: 30
          readinessProbe:
            grpc: {port: 50052, service: posebridge.v1.Teleop}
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
      securityContext:
        seccompProfile: {type: RuntimeDefault}
      volumes:
        - name: config
          configMap: {name: posebridge-config}
