apiVersion: v1
kind: Service
metadata:
  name: posebridge-api
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
spec:
  selector: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
  ports:
    - {name: http, port: 8080, targetPort: http}
    # TLS (HTTP/2 by ALPN) on both.
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9102, targetPort: metrics}
