# TEMPLATE, not applied by `kubectl apply -f deploy/k8s/`. One `<name> <roles> <token>` per
# line, roles `plan` (Plan, PlanStream) and `info` (GetModelInfo); generate tokens with
# `openssl rand -hex 32`, then
#   kubectl -n multigrasp create secret generic multigrasp-tokens --from-file=tokens=./tokens
# The placeholders below contain spaces, so a server given them refuses to start.
apiVersion: v1
kind: Secret
metadata:
  name: multigrasp-tokens
  namespace: multigrasp
type: Opaque
stringData:
  tokens: |
    # name       roles       token
    cell-01      plan        <REPLACE: openssl rand -hex 32>
    dashboard    info        <REPLACE: openssl rand -hex 32>
