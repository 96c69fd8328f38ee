apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: posebridge-api
spec:
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: api}
---
# Voluntary disruptions (node drains) take teleop pods one at a time. A replica's robots
# do not move while it is away (they are refused elsewhere, never driven by two pods):
# their controllers reconnect when it is back.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: posebridge-teleop
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: posebridge, app.kubernetes.io/component: teleop}
