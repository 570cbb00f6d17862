"""Consistency checks of deploy/ that no schema expresses: the manifests, the compose stack
and the image agree with the server's configuration and metrics. Run by validate.sh.

Usage: check_deploy.py DEPLOY_DIR [OUT_DIR]  (OUT_DIR: where to write the ConfigMap's TOML,
so the Rust test can load it with the server's own `Config`).
"""

import json
import pathlib
import re
import sys
import tomllib

import yaml

errors = []


def check(cond, msg):
    if not cond:
        errors.append(msg)


def port_of(addr):
    return int(addr.rsplit(":", 1)[1])


def load_k8s(deploy):
    docs = {}
    for path in sorted((deploy / "k8s").rglob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            if doc:
                docs[(doc["kind"], doc["metadata"]["name"])] = doc
    return docs


def check_k8s(docs, out_dir):
    cm = docs[("ConfigMap", "multigrasp-config")]
    toml_text = cm["data"]["multigrasp.toml"]
    config = tomllib.loads(toml_text)
    if out_dir:
        pathlib.Path(out_dir, "configmap-multigrasp.toml").write_text(toml_text)
    server = config["server"]

    dep = docs[("Deployment", "multigrasp")]
    pod = dep["spec"]["template"]
    spec = pod["spec"]
    labels = pod["metadata"]["labels"]
    check(dep["spec"]["selector"]["matchLabels"].items() <= labels.items(), "Deployment selector must match its pods")
    (c,) = [c for c in spec["containers"] if c["name"] == "planner"]
    ports = {p["name"]: p["containerPort"] for p in c["ports"]}
    check(ports.get("grpc") == port_of(server["listen"]), "container port grpc != server.listen")
    check(ports.get("metrics") == port_of(server["metrics_listen"]), "container port metrics != server.metrics_listen")
    check(ports.get("health") == port_of(server["health_listen"]), "container port health != server.health_listen")
    check(pod["metadata"]["annotations"].get("prometheus.io/port") == str(ports.get("metrics")), "scrape annotation port")
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        grpc = c[probe].get("grpc")
        check(grpc is not None, f"{probe} must be a native gRPC probe")
        if grpc:
            check(grpc["port"] == port_of(server["health_listen"]), f"{probe} must use the plaintext health port")
            check("service" in grpc, f"{probe} must name a service")
    check(c["readinessProbe"]["grpc"]["service"] == "multigrasp.v1.GraspPlanner", "readiness asks for the planner service")

    grace_s = server.get("shutdown_grace_ms", 10_000) / 1000
    pre_stop = c["lifecycle"]["preStop"]["sleep"]["seconds"]
    termination = spec["terminationGracePeriodSeconds"]
    check(termination >= pre_stop + grace_s + 1,
          f"terminationGracePeriodSeconds {termination} < preStop {pre_stop} + shutdown_grace {grace_s} s + 1 s")

    env = {e["name"]: e.get("value") for e in c.get("env", [])}
    mounts = {m["mountPath"]: m["name"] for m in c["volumeMounts"]}
    cfg_path = pathlib.PurePosixPath(env["MULTIGRASP_CONFIG"])
    check(str(cfg_path.parent) in mounts, "MULTIGRASP_CONFIG must lie in a mounted volume")
    files = [config.get("server", {}).get("tls", {}).get(k) for k in ("cert", "key", "client_ca")]
    files.append(config.get("auth", {}).get("tokens_file"))
    for f in filter(None, files):
        check(str(pathlib.PurePosixPath(f).parent) in mounts, f"{f} is not in a mounted volume")
    volumes = {v["name"]: v for v in spec["volumes"]}
    for name in mounts.values():
        check(name in volumes, f"volume {name} is mounted but not defined")
    secret_names = {v["secret"]["secretName"] for v in volumes.values() if "secret" in v}
    for v in volumes.values():
        mode = v.get("secret", {}).get("defaultMode", 0o644)
        if "secret" in v and not mode & 0o004:
            check(spec["securityContext"].get("fsGroup") == spec["securityContext"].get("runAsGroup"),
                  f"secret volume {v['name']} is not world-readable: fsGroup must be the server's group")
    for s in secret_names:
        check(("Secret", s) in docs, f"Secret {s} has no template under k8s/secrets/")
    check(c["resources"]["requests"].get("cpu") and c["resources"]["requests"].get("memory"), "resource requests")
    check(c["securityContext"].get("readOnlyRootFilesystem") is True, "read-only root filesystem")
    check(spec["securityContext"].get("runAsNonRoot") is True, "runAsNonRoot")

    svc = docs[("Service", "multigrasp-headless")]
    check(svc["spec"].get("clusterIP") == "None", "the Service must be headless")
    check(svc["spec"]["selector"].items() <= labels.items(), "Service selector must match the pods")
    check(all(p["targetPort"] in ports for p in svc["spec"]["ports"]), "Service targetPort must name a container port")

    hpa = docs[("HorizontalPodAutoscaler", "multigrasp")]
    check(hpa["spec"]["scaleTargetRef"]["name"] == "multigrasp", "HPA target")
    check(hpa["spec"]["minReplicas"] >= 2, "HPA minReplicas >= 2 keeps the PDB satisfiable")
    pdb = docs[("PodDisruptionBudget", "multigrasp")]
    check(pdb["spec"]["selector"]["matchLabels"].items() <= labels.items(), "PDB selector must match the pods")
    for (kind, name), doc in docs.items():
        if kind != "Namespace":
            check(doc["metadata"].get("namespace") == "multigrasp", f"{kind}/{name} must be in namespace multigrasp")


def check_compose(deploy, metric_names):
    image_config = tomllib.loads((deploy / "config" / "multigrasp.toml").read_text())
    compose = yaml.safe_load((deploy / "compose.yaml").read_text())
    services = compose["services"]
    for s in ("planner", "prometheus", "grafana", "loadgen"):
        check(s in services, f"compose service {s} missing")
    prom = yaml.safe_load((deploy / "prometheus" / "prometheus.yml").read_text())
    targets = [t for job in prom["scrape_configs"] for sc in job["static_configs"] for t in sc["targets"]]
    metrics_port = port_of(image_config["server"]["metrics_listen"])
    check(f"planner:{metrics_port}" in targets, f"Prometheus must scrape planner:{metrics_port}")
    grace = services["planner"]["stop_grace_period"]
    check(int(grace.rstrip("s")) > image_config["server"]["shutdown_grace_ms"] / 1000, "stop_grace_period <= drain")
    loadgen = services["loadgen"]
    check(any(f"planner:{port_of(image_config['server']['listen'])}" in a for a in loadgen["command"]), "loadgen target")

    for path in (deploy / "grafana" / "dashboards").glob("*.json"):
        dash = json.loads(path.read_text())
        exprs = [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]
        check(exprs, f"{path.name}: no queries")
        for e in exprs:
            for name in re.findall(r"\b(multigrasp_[a-z_]+)", e):
                base = re.sub(r"_(bucket|sum|count)$", "", name)
                check(base in metric_names, f"{path.name}: {name} is not a metric of src/metrics.rs")


def check_dockerfile(deploy):
    text = (deploy / "docker" / "Dockerfile").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    check(sum(ln.startswith("FROM ") for ln in lines) >= 2, "Dockerfile must be multi-stage")
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    check(users and all(u.split(":")[0] not in ("0", "root") for u in users), "Dockerfile must run as non-root")
    check(any(ln.startswith("HEALTHCHECK ") for ln in lines), "Dockerfile needs a HEALTHCHECK")
    check("--mount=type=cache" in text, "Dockerfile should cache dependencies")
    check(not re.search(r"\b(curl|wget)\b|^ADD\s+https?:", text, re.M), "the image build must download nothing")
    for ln in lines:
        if ln.startswith(("ENTRYPOINT", "CMD")):
            check(ln.split(None, 1)[1].startswith("["), f"exec form: {ln}")
    check((deploy.parent / ".dockerignore").exists(), ".dockerignore at the repository root")


def main():
    deploy = pathlib.Path(sys.argv[1])
    out_dir = sys.argv[2] if len(sys.argv) > 2 and sys.argv[2] else None
    metrics_rs = (deploy.parent / "src" / "metrics.rs").read_text()
    metric_names = set(re.findall(r'const [A-Z_]+: &str = "(multigrasp_[a-z_]+)"', metrics_rs))
    check(metric_names, "no metric names found in src/metrics.rs")
    check_k8s(load_k8s(deploy), out_dir)
    check_compose(deploy, metric_names)
    check_dockerfile(deploy)
    for e in errors:
        print(f"deploy check: {e}", file=sys.stderr)
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
