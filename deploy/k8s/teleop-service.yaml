apiVersion: v1
kind: Service
metadata:
  name: posebridge-teleop
  labels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
spec:
  selector: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
  ports:
    - {name: teleop, port: 50052, targetPort: teleop}
    # Metrics are scraped from every pod, teleop ones included (the operations port).
    - {name: metrics, port: 9102, targetPort: metrics}
