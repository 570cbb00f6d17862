# TEMPLATE, not applied by `kubectl apply -f deploy/k8s/`. Create the real Secret with
#   kubectl -n multigrasp create secret generic multigrasp-tls \
#     --from-file=tls.crt=server.crt --from-file=tls.key=server.key --from-file=ca.crt=clients-ca.crt
# (ca.crt only for mutual TLS), or let cert-manager issue it under this name. The
# placeholders below are not PEM: a server given them refuses to start.
apiVersion: v1
kind: Secret
metadata:
  name: multigrasp-tls
  namespace: multigrasp
type: Opaque
stringData:
  tls.crt: "<REPLACE: PEM certificate chain of the server>"
  tls.key: "<REPLACE: PEM private key of tls.crt>"
  ca.crt: "<REPLACE: PEM CA of the client certificates, for mutual TLS>"
