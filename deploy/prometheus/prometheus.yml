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
      - targets: ["posebridge:8080"]
