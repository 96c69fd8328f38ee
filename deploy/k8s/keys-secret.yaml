# The API keys file (auth.keys_file). It holds key ids, scopes and SHA-256 hashes of the
# secrets, never the secrets. Shipped empty: every request is refused (401) until keys are
# added. Make keys with `posebridge keys create --file keys.toml --id ID --scopes SCOPES`
# (the token is printed once), then replace this Secret:
#   kubectl -n posebridge create secret generic posebridge-keys --from-file=keys.toml \
#     --dry-run=client -o yaml | kubectl apply -f -
# The pods reload the file within tls.reload_interval_ms of the kubelet updating it.
apiVersion: v1
kind: Secret
metadata:
  name: posebridge-keys
type: Opaque
stringData:
  keys.toml: ""
