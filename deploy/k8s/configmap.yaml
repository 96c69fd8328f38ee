# The service's config file (the same TOML as --config); flags and env override it.
apiVersion: v1
kind: ConfigMap
metadata:
  name: posebridge-config
data:
  config.toml: |
    [server]
    http_addr = "0.0.0.0:8080"
    grpc_addr = "0.0.0.0:50051"
    teleop_addr = "0.0.0.0:50052"
    max_in_flight = 16
    request_timeout_ms = 2000

    [runtime]
    workers = 2
    intra_threads = 1

    [teleop]
    hold_timeout_ms = 100
    max_sessions = 4

    [logging]
    format = "json"
