"""Validates deploy/k8s against the Kubernetes API schemas (kubernetes-validate, offline),
checks the kustomization's resource list, the ServiceMonitor's shape (a CRD, not in the
core schemas), the ConfigMap's config.toml with `posebridge check-config`, and that every
memory limit (each Deployment's `limits.memory`, compose's `mem_limit`) equals the
`memory.limit_mib` the service budgets decoding against.
Usage: check_k8s.py DIR POSEBRIDGE_BINARY [COMPOSE_FILE]"""

import json
import pathlib
import re
import subprocess
import sys
import tempfile

import kubernetes_validate
import yaml

K8S_VERSION = "1.30.0"
UNITS = {"Ki": 1 / 1024, "Mi": 1, "Gi": 1024, "k": 1000 / 2**20, "m": 10**6 / 2**20, "g": 10**9 / 2**20,
         "M": 10**6 / 2**20, "G": 10**9 / 2**20, "b": 1 / 2**20}


def mib(quantity):
    """A Kubernetes quantity (1Gi, 512Mi) or compose size (1024m, 1g: binary in compose) in MiB."""
    m = re.fullmatch(r"(\d+)([A-Za-z]*)", str(quantity))
    if not m:
        sys.exit(f"cannot read the memory quantity {quantity!r}")
    n, unit = int(m.group(1)), m.group(2)
    compose_binary = {"k": 1 / 1024, "m": 1, "g": 1024, "b": 1 / 2**20}
    return n * (compose_binary[unit] if unit in compose_binary else UNITS.get(unit, 1 / 2**20))


def limit_mib(binary, config=None):
    cmd = [binary, "check-config"] + (["--config", config] if config else [])
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"config is refused: {r.stderr.strip()}")
    return json.loads(r.stdout)["memory"]["limit_mib"]


def main():
    base, binary = pathlib.Path(sys.argv[1]), sys.argv[2]
    kustomization = yaml.safe_load((base / "kustomization.yaml").read_text())
    checked = 0
    kinds = set()
    config_limit, memory_limits = None, []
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
                    config_limit = limit_mib(binary, f.name)
            if doc["kind"] == "Deployment":
                for c in doc["spec"]["template"]["spec"]["containers"]:
                    memory_limits.append((f"{name} {c['name']}", mib(c["resources"]["limits"]["memory"])))
    for want in ["Deployment", "Service", "HorizontalPodAutoscaler", "PodDisruptionBudget", "ConfigMap", "ServiceMonitor"]:
        if want not in kinds:
            sys.exit(f"no {want} in the kustomization")
    for where, limit in memory_limits:
        if limit != config_limit:
            sys.exit(f"{where}: limits.memory is {limit} MiB, the ConfigMap's memory.limit_mib {config_limit}")
    if len(sys.argv) > 3:
        compose = yaml.safe_load(pathlib.Path(sys.argv[3]).read_text())["services"]["posebridge"]
        built_in = limit_mib(binary)
        if "mem_limit" not in compose or mib(compose["mem_limit"]) != built_in:
            sys.exit(f"compose mem_limit {compose.get('mem_limit')} != the built-in memory.limit_mib {built_in}")
        print(f"compose mem_limit agrees with memory.limit_mib ({built_in} MiB)")
    print(f"{checked} Kubernetes objects valid against the {K8S_VERSION} schemas; "
          f"{len(memory_limits)} memory limits equal memory.limit_mib ({config_limit} MiB)")


if __name__ == "__main__":
    main()
