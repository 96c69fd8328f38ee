# For the Prometheus Operator: scrape /metrics on every posebridge pod (API and teleop).
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: posebridge
  labels: {release: prometheus}
spec:
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge}
  endpoints:
    # The operations port: plain HTTP, no key (server.metrics_addr).
    - port: metrics
      path: /metrics
      interval: 15s
