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

    # Equal to the Deployments' limits.memory (deploy/check_k8s.py checks it); decoded
    # frames may use limit_mib - reserved_mib (docs/reliability.md).
    [memory]
    limit_mib = 1024
    reserved_mib = 512

    [logging]
    format = "json"
