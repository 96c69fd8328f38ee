# Prometheus for the compose stack: scrape posebridge every 5 s and evaluate its alerts.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - alerts.yml

scrape_configs:
  - job_name: posebridge
    scrape_interval: 5s
    metrics_path: /metrics
    static_configs:
      # The operations port (server.metrics_addr): plain HTTP, no key, not published.
      - targets: ["posebridge:9102"]
