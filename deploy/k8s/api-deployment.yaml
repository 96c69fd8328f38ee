# The stateless API (REST + unary gRPC): any replica serves any request.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: posebridge-api
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
  strategy:
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
    spec:
      terminationGracePeriodSeconds: 15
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
            httpGet: {path: /readyz, port: http}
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
