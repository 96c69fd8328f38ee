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
    # Metrics and probes, plain HTTP without keys: reachable only from the monitoring
    # namespace and the kubelet (networkpolicy.yaml).
    metrics_addr = "0.0.0.0:9102"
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

    # Keys (Secret posebridge-keys) and certificates (Secret posebridge-tls, written by
    # cert-manager: certificate.example.yaml) are reloaded when the Secrets change.
    [auth]
    keys_file = "/etc/posebridge/keys/keys.toml"

    [tls]
    cert_file = "/etc/posebridge/tls/tls.crt"
    key_file = "/etc/posebridge/tls/tls.key"
    # Robot controllers may authenticate with a client certificate (keys' cert_cn);
    # other clients present a token.
    client_ca_file = "/etc/posebridge/tls/ca.crt"
    client_cert_optional = true

    # The teleop replicas' peers: StopAll fans out to each at its per-pod Service's unary
    # port (teleop-service.yaml), verified as the router verifies them. The StatefulSet
    # sets replicas and ordinal; with one replica (the API Deployment) nothing fans out.
    [cluster]
    peer_url = "https://posebridge-teleop-{ordinal}:50051"
    peer_ca_file = "/etc/posebridge/tls/ca.crt"
    peer_tls_name = "posebridge-teleop"
    peer_timeout_ms = 1000

    [logging]
    format = "json"
