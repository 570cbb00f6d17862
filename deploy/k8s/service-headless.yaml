# Headless: DNS returns every ready pod's IP, so the planner client
# (dns:///multigrasp-headless.multigrasp.svc.cluster.local:50051) balances per request
# across them. A ClusterIP Service would pin each HTTP/2 connection to one pod.
apiVersion: v1
kind: Service
metadata:
  name: multigrasp-headless
  namespace: multigrasp
  labels:
    app.kubernetes.io/name: multigrasp
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: multigrasp
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
