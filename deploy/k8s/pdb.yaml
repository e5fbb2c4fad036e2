apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: roompose
spec:
  # A voluntary disruption (node drain, upgrade) takes one replica at a time.
  maxUnavailable: 1
  selector:
    matchLabels: {app: roompose}
