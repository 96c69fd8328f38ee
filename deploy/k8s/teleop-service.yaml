apiVersion: v1
kind: Service
metadata:
  name: posebridge-teleop
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
spec:
  selector: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
  ports:
    - {name: teleop, port: 50052, targetPort: teleop, appProtocol: kubernetes.io/h2c}
    # Metrics are scraped from every pod, teleop ones included.
    - {name: http, port: 8080, targetPort: http}
