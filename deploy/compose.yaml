# Local stack: the planner, Prometheus scraping it, Grafana with the provisioned
# dashboard, and a load generator. From the repository root:
#   docker compose -f deploy/compose.yaml up --build
# Grafana: http://127.0.0.1:3000 (dashboard "multigrasp"), Prometheus: http://127.0.0.1:9090.
# Plaintext and without tokens: a developer's machine. See README "Deploy" for TLS/tokens.
name: multigrasp

services:
  planner:
    build:
      context: ..
      dockerfile: deploy/docker/Dockerfile
      target: runtime
    image: multigrasp:local
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:9464:9464"
    environment:
      RUST_LOG: info
    # SIGTERM, then the server drains for up to shutdown_grace_ms (10 s) before exiting.
    stop_grace_period: 15s
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v3.5.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=2d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      - planner

  grafana:
    image: grafana/grafana:12.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/multigrasp.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      - prometheus

  loadgen:
    build:
      context: ..
      dockerfile: deploy/docker/Dockerfile
      target: loadgen
    image: multigrasp-loadgen:local
    command:
      - --target=http://planner:50051
      - --concurrency=4
      - --duration-s=3600
    depends_on:
      planner:
        condition: service_healthy
