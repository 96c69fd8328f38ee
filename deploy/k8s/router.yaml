# The router: nginx (router/nginx.conf, generated into the ConfigMap posebridge-router by
# kustomization.yaml) hashing each request on its robot id to the teleop replica that
# owns it. Stateless: every router pod hashes the same way, so any of them routes a robot
# to the same replica.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: posebridge-router
  labels: {app.kubernetes.io/name: posebridge-router, app.kubernetes.io/component: router}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge-router, app.kubernetes.io/component: router}
  strategy:
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels:
        app.kubernetes.io/name: posebridge-router
        app.kubernetes.io/component: router
        # The teleop pods admit it (networkpolicy.yaml).
        posebridge.io/client: "true"
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: nginx
          # Debian-based official image; grpc_pass and http2 are built in.
          image: nginx:1.26-bookworm
          command: ["nginx", "-c", "/etc/nginx/posebridge/nginx.conf", "-g", "daemon off;"]
          ports:
            - {name: http, containerPort: 8080}
            - {name: teleop, containerPort: 50052}
            - {name: health, containerPort: 8081}
          livenessProbe:
            httpGet: {path: /healthz, port: health}
            periodSeconds: 10
          readinessProbe:
            httpGet: {path: /healthz, port: health}
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 64Mi}
            limits: {cpu: "1", memory: 256Mi}
          securityContext:
            runAsNonRoot: true
            # The image's nginx user.
            runAsUser: 101
            runAsGroup: 101
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/nginx/posebridge, readOnly: true}
            - {name: tls, mountPath: /etc/nginx/tls, readOnly: true}
            - {name: tmp, mountPath: /tmp}
            - {name: cache, mountPath: /var/cache/nginx}
      securityContext:
        seccompProfile: {type: RuntimeDefault}
        fsGroup: 101
      volumes:
        - name: config
          configMap: {name: posebridge-router}
        # The service's certificate (its dnsNames include posebridge-teleop, the name
        # clients use and the name the router verifies the replicas by).
        - name: tls
          secret: {secretName: posebridge-tls, defaultMode: 0440}
        - name: tmp
          emptyDir: {}
        - name: cache
          emptyDir: {}
---
# Router pods one at a time: the other keeps routing (any router pod routes alike).
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: posebridge-router
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge-router, app.kubernetes.io/component: router}
