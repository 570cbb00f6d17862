# Prometheus for the compose stack: scrapes the planner's metrics port.
global:
  scrape_interval: 5s
  evaluation_interval: 15s

scrape_configs:
  - job_name: multigrasp
    static_configs:
      - targets:
          - planner:9464
