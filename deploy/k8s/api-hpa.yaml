# Scales the stateless API on CPU and on model queue wait. The queue-wait metric comes
# from prometheus-adapter (rules in deploy/k8s/prometheus-adapter-rules.yaml):
# the per-pod p90 of posebridge_queue_wait_seconds over 2 minutes.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: posebridge-api
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: posebridge-api
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
    - type: Pods
      pods:
        metric: {name: posebridge_queue_wait_p90_seconds}
        target: {type: AverageValue, averageValue: 20m}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
