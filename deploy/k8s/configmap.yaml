# The server's TOML configuration (keys: `Config` in src/config.rs). TLS and tokens are on:
# the Deployment mounts the Secrets `multigrasp-tls` and `multigrasp-tokens` (see secrets/).
apiVersion: v1
kind: ConfigMap
metadata:
  name: multigrasp-config
  namespace: multigrasp
  labels:
    app.kubernetes.io/name: multigrasp
data:
  multigrasp.toml: |
    [server]
    listen = "0.0.0.0:50051"
    metrics_listen = "0.0.0.0:9464"
    # Plaintext, health only: the kubelet's gRPC probe speaks neither TLS nor tokens.
    health_listen = "0.0.0.0:8081"
    # The drain after SIGTERM; terminationGracePeriodSeconds in deployment.yaml covers
    # the preStop sleep plus this plus a margin.
    shutdown_grace_ms = 10000

    [server.tls]
    cert = "/etc/multigrasp/tls/tls.crt"
    key = "/etc/multigrasp/tls/tls.key"
    # Mutual TLS: every cell must present a certificate signed by this CA.
    # client_ca = "/etc/multigrasp/tls/ca.crt"

    [auth]
    tokens_file = "/etc/multigrasp/auth/tokens"

    [batcher]
    max_batch_size = 4
    max_queue_delay_us = 2000
    queue_capacity = 64

    [planner]
    # The learned planner with the embedded default model (the server's default);
    # "analytic" for the geometric planner without learning.
    kind = "multigraspnet"
