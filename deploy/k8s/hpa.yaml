# CPU-driven: a replica is CPU-bound (see deployment.yaml). Clients pick up new pods when
# their resolver refreshes the headless Service's DNS.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: multigrasp
  namespace: multigrasp
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: multigrasp
  minReplicas: 3
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
