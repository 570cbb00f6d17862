apiVersion: v1
kind: Namespace
metadata:
  name: multigrasp
  labels:
    app.kubernetes.io/part-of: multigrasp
