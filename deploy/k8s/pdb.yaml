apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: posebridge-api
spec:
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
---
# Voluntary disruptions (node drains) take teleop pods one at a time, so streams move
# to the other replica rather than all at once.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: posebridge-teleop
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
