"""Validates deploy/k8s against the Kubernetes API schemas (kubernetes-validate, offline),
checks the kustomization's resource list, the ServiceMonitor's shape (a CRD, not in the
core schemas), and the ConfigMap's config.toml with `posebridge check-config`.
Usage: check_k8s.py DIR POSEBRIDGE_BINARY"""

import pathlib
import subprocess
import sys
import tempfile

import kubernetes_validate
import yaml

K8S_VERSION = "1.30.0"


def main():
    base, binary = pathlib.Path(sys.argv[1]), sys.argv[2]
    kustomization = yaml.safe_load((base / "kustomization.yaml").read_text())
    checked = 0
    kinds = set()
    for name in kustomization["resources"]:
        path = base / name
        if not path.exists():
            sys.exit(f"kustomization lists {name}, which does not exist")
        for doc in yaml.safe_load_all(path.read_text()):
            kinds.add(doc["kind"])
            if doc["apiVersion"].startswith("monitoring.coreos.com/"):
                ep = doc["spec"]["endpoints"]
                assert doc["kind"] == "ServiceMonitor" and ep and all("port" in e for e in ep), name
                assert doc["spec"]["selector"]["matchLabels"], name
                checked += 1
                continue
            try:
                kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
            except kubernetes_validate.ValidationError as e:
                sys.exit(f"{name}: {doc['kind']} {doc['metadata']['name']}: {e.message} at {list(e.path)}")
            checked += 1
            if doc["kind"] == "ConfigMap":
                with tempfile.NamedTemporaryFile("w", suffix=".toml") as f:
                    f.write(doc["data"]["config.toml"])
                    f.flush()
                    r = subprocess.run([binary, "check-config", "--config", f.name], capture_output=True, text=True)
                    if r.returncode != 0:
                        sys.exit(f"{name}: config.toml is refused: {r.stderr.strip()}")
    for want in ["Deployment", "Service", "HorizontalPodAutoscaler", "PodDisruptionBudget", "ConfigMap", "ServiceMonitor"]:
        if want not in kinds:
            sys.exit(f"no {want} in the kustomization")
    print(f"{checked} Kubernetes objects valid against the {K8S_VERSION} schemas")


if __name__ == "__main__":
    main()
