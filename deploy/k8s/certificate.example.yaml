# An example for cert-manager (not in kustomization.yaml: it needs cert-manager's CRDs).
# A private CA issues the server certificate into Secret posebridge-tls (tls.crt, tls.key,
# ca.crt), which the pods mount; cert-manager renews it before expiry and posebridge reloads
# it without a restart. Robot controllers get client certificates from the same CA (a
# Certificate with usages [client auth] and commonName = the key's cert_cn).
#   kubectl apply -n posebridge -f deploy/k8s/certificate.example.yaml
apiVersion: cert-manager.io/v1
kind: Issuer
metadata:
  name: posebridge-selfsigned
spec:
  selfSigned: {}
---
apiVersion: cert-manager.io/v1
kind: Certificate
metadata:
  name: posebridge-ca
spec:
  isCA: true
  commonName: posebridge CA
  secretName: posebridge-ca
  duration: 8760h
  privateKey: {algorithm: ECDSA, size: 256}
  issuerRef: {name: posebridge-selfsigned, kind: Issuer}
---
apiVersion: cert-manager.io/v1
kind: Issuer
metadata:
  name: posebridge-ca
spec:
  ca: {secretName: posebridge-ca}
---
apiVersion: cert-manager.io/v1
kind: Certificate
metadata:
  name: posebridge-tls
spec:
  secretName: posebridge-tls
  duration: 2160h
  renewBefore: 360h
  privateKey: {algorithm: ECDSA, size: 256, rotationPolicy: Always}
  usages: [server auth]
  dnsNames:
    - posebridge-api
    - posebridge-api.posebridge.svc
    - posebridge-teleop
    - posebridge-teleop.posebridge.svc
  issuerRef: {name: posebridge-ca, kind: Issuer}
---
# A robot controller's client certificate: its commonName is the cert_cn of its key.
apiVersion: cert-manager.io/v1
kind: Certificate
metadata:
  name: robot-so101
spec:
  secretName: robot-so101-tls
  commonName: robot-so101
  usages: [client auth]
  privateKey: {algorithm: ECDSA, size: 256}
  issuerRef: {name: posebridge-ca, kind: Issuer}
