# posebridge beside Prometheus and Grafana: `deploy/local-ca.sh` (once: a local CA,
# certificates, keys and config in deploy/local/), then
# `docker compose -f deploy/compose.yaml up --build`.
# Every port is published on the host's loopback only; posebridge speaks TLS with keys
# (docs/security.md). Grafana at http://localhost:3000 (anonymous viewer), Prometheus at
# http://localhost:9090.
services:
  posebridge:
    build:
      context: ..
      dockerfile: deploy/docker/Dockerfile
    image: posebridge:latest
    read_only: true
    security_opt: ["no-new-privileges:true"]
    cap_drop: [ALL]
    ports: ["127.0.0.1:8080:8080", "127.0.0.1:50051:50051", "127.0.0.1:50052:50052"]
    environment:
      POSEBRIDGE_LOG_FORMAT: json
      POSEBRIDGE_CONFIG: /etc/posebridge/config.toml
    volumes:
      - ./local:/etc/posebridge:ro
    # The operations port (9102: metrics and probes, plain HTTP) is not published.
    healthcheck:
      test: ["CMD", "/opt/posebridge/bin/posebridge", "probe", "--url", "http://127.0.0.1:9102/readyz"]
      interval: 10s
      timeout: 3s
      start_period: 30s
      retries: 3
    # The built-in memory.limit_mib (1024); deploy/check_k8s.py checks they agree.
    mem_limit: 1024m
    stop_grace_period: 30s
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v2.53.2
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=7d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
    ports: ["127.0.0.1:9090:9090"]
    depends_on: [posebridge]

  grafana:
    image: grafana/grafana:11.2.2
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/posebridge.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports: ["127.0.0.1:3000:3000"]
    depends_on: [prometheus]
