"""Validates deploy/k8s against the Kubernetes API schemas (kubernetes-validate, offline),
checks the kustomization's resource list, the ServiceMonitor's shape (a CRD, not in the
core schemas), the ConfigMap's config.toml with `posebridge check-config`, and that every
memory limit (each Deployment's `limits.memory`, compose's `mem_limit`) equals the
`memory.limit_mib` the service budgets decoding against, and that the teleop replicas and
the router agree on the cluster (check_cluster: one count everywhere, peers in ordinal order,
plain `hash`, the config valid as each replica gets it).
Usage: check_k8s.py DIR POSEBRIDGE_BINARY [COMPOSE_FILE]"""

import json
import os
import pathlib
import re
import shutil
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


def checked_config(binary, config=None, env=None):
    """The effective configuration `posebridge check-config` prints (exits if refused)."""
    cmd = [binary, "check-config"] + (["--config", config] if config else [])
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        sys.exit(f"config is refused: {r.stderr.strip()}")
    return json.loads(r.stdout)


def limit_mib(binary, config=None):
    return checked_config(binary, config)["memory"]["limit_mib"]


def upstreams(nginx_conf):
    """{upstream name: (its hash directive, [server addresses])} of an nginx config."""
    found = {}
    for m in re.finditer(r"upstream\s+(\S+)\s*\{(.*?)\}", nginx_conf, re.S):
        body = [line.split("#")[0].strip() for line in m.group(2).splitlines()]
        hashes = [line for line in body if line.startswith("hash ")]
        servers = [line.split()[1] for line in body if line.startswith("server ")]
        found[m.group(1)] = (hashes, servers)
    return found


def nginx_syntax(base):
    """`nginx -t` on the router's config as the pod gets it: the ConfigMap's files, with the
    paths moved into a temp dir, the peers' names on loopback (nginx resolves them at
    start) and a throwaway certificate. Needs nginx (make setup installs it) and openssl."""
    nginx = shutil.which("nginx") or "/usr/sbin/nginx"
    if not os.path.exists(nginx):
        sys.exit("nginx not found: make setup (tools/setup_nginx.sh) installs it")
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        (d / "conf").mkdir()
        (d / "tls").mkdir()
        subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                        "-keyout", d / "tls/tls.key", "-out", d / "tls/tls.crt", "-subj", "/CN=posebridge-teleop",
                        "-days", "1"], check=True, capture_output=True)
        shutil.copy(d / "tls/tls.crt", d / "tls/ca.crt")
        for f in (base / "router").glob("*.conf"):
            text = f.read_text().replace("/tmp/", f"{d}/").replace("/etc/nginx/tls/", f"{d}/tls/")
            text = text.replace("/etc/nginx/posebridge/", f"{d}/conf/")
            text = re.sub(r"server posebridge-teleop-\d+:", "server 127.0.0.1:", text)
            (d / "conf" / f.name).write_text(text)
        r = subprocess.run([nginx, "-t", "-p", d, "-c", d / "conf/nginx.conf", "-e", d / "error.log"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"router/nginx.conf: nginx -t failed: {r.stderr.strip()}")
    print("router/nginx.conf: nginx -t passes")


def check_cluster(base, docs, binary, config_text):
    """The StatefulSet's replicas = its POSEBRIDGE_CLUSTER_REPLICAS = the router's peers per
    upstream, which are posebridge-teleop-0..n-1 in order (peer i is replica i), each a
    Service selecting that pod; the hash is plain (src/teleop/shard.rs is its twin); the
    ConfigMap's config passes check-config as the last replica gets it."""
    sts = [d for d in docs if d["kind"] == "StatefulSet"]
    if len(sts) != 1:
        sys.exit(f"expected one StatefulSet (the teleop replicas), found {len(sts)}")
    sts = sts[0]
    n = sts["spec"]["replicas"]
    name = sts["metadata"]["name"]
    env = {e["name"]: e for c in sts["spec"]["template"]["spec"]["containers"] for e in c.get("env", [])}
    declared = env.get("POSEBRIDGE_CLUSTER_REPLICAS", {}).get("value")
    if declared != str(n):
        sys.exit(f"StatefulSet {name}: POSEBRIDGE_CLUSTER_REPLICAS is {declared!r}, spec.replicas {n}")
    index = env.get("POSEBRIDGE_CLUSTER_ORDINAL", {}).get("valueFrom", {}).get("fieldRef", {}).get("fieldPath")
    if index != "metadata.labels['apps.kubernetes.io/pod-index']":
        sys.exit(f"StatefulSet {name}: POSEBRIDGE_CLUSTER_ORDINAL must come from the pod-index label, not {index!r}")
    conf = (base / "router" / "nginx.conf").read_text()
    ups = upstreams(conf)
    if not ups:
        sys.exit("router/nginx.conf has no upstream")
    for up, (hashes, servers) in ups.items():
        # StopAll's upstream is round robin (any replica fans it out to all); the robots'
        # are hashed.
        want_hash = [] if up == "posebridge_teleop_unary" else ["hash $posebridge_robot;"]
        if hashes != want_hash:
            sys.exit(f"router upstream {up}: needs exactly {want_hash or 'no hash'} (plain, not consistent), has {hashes}")
        hosts = [s.rsplit(":", 1)[0] for s in servers]
        want = [f"{name}-{i}" for i in range(n)]
        if hosts != want:
            sys.exit(f"router upstream {up}: peers {hosts}, want {want} (one per replica, in ordinal order)")
    services = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Service"}
    for i in range(n):
        svc = services.get(f"{name}-{i}")
        want = {"statefulset.kubernetes.io/pod-name": f"{name}-{i}"}
        if svc is None or svc["spec"].get("selector") != want:
            sys.exit(f"no Service {name}-{i} selecting pod {name}-{i} (the router's peer {i})")
    with tempfile.NamedTemporaryFile("w", suffix=".toml") as f:
        f.write(config_text)
        f.flush()
        env_vars = dict(os.environ, POSEBRIDGE_CLUSTER_REPLICAS=str(n), POSEBRIDGE_CLUSTER_ORDINAL=str(n - 1))
        cluster = checked_config(binary, f.name, env_vars)["cluster"]
    if (cluster["replicas"], cluster["ordinal"]) != (n, n - 1):
        sys.exit(f"the last replica's effective [cluster] is {cluster}, want replicas {n}, ordinal {n - 1}")
    # StopAll reaches every replica at its per-pod Service's unary port.
    peer = (cluster.get("peer_url") or "").replace("{ordinal}", "0")
    if not peer.startswith(f"https://{name}-0:"):
        sys.exit(f"[cluster] peer_url {cluster.get('peer_url')!r} must name the per-pod Services {name}-{{ordinal}}")
    nginx_syntax(base)
    print(f"cluster: {n} replicas, the router's {len(ups)} upstreams list them in ordinal order")


def main():
    base, binary = pathlib.Path(sys.argv[1]), sys.argv[2]
    kustomization = yaml.safe_load((base / "kustomization.yaml").read_text())
    checked = 0
    kinds = set()
    config_limit, config_text, memory_limits, docs = None, None, [], []
    for generator in kustomization.get("configMapGenerator", []):
        for f in generator.get("files", []):
            if not (base / f).is_file():
                sys.exit(f"configMapGenerator {generator['name']} lists {f}, which does not exist")
    for name in kustomization["resources"]:
        path = base / name
        if not path.exists():
            sys.exit(f"kustomization lists {name}, which does not exist")
        for doc in yaml.safe_load_all(path.read_text()):
            kinds.add(doc["kind"])
            docs.append(doc)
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
                config_text = doc["data"]["config.toml"]
                with tempfile.NamedTemporaryFile("w", suffix=".toml") as f:
                    f.write(config_text)
                    f.flush()
                    config_limit = limit_mib(binary, f.name)
            if doc["kind"] in ("Deployment", "StatefulSet"):
                # posebridge's containers (the router's nginx has its own budget).
                for c in doc["spec"]["template"]["spec"]["containers"]:
                    if c["image"] != "posebridge":
                        continue
                    memory_limits.append((f"{name} {c['name']}", mib(c["resources"]["limits"]["memory"])))
    check_cluster(base, docs, binary, config_text)
    for want in ["Deployment", "StatefulSet", "Service", "HorizontalPodAutoscaler", "PodDisruptionBudget", "ConfigMap", "ServiceMonitor"]:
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
