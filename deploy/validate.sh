#!/usr/bin/env bash
# Static validation of deploy/: lints every YAML file, validates every Kubernetes manifest
# against the Kubernetes schemas (oldest and newest supported version), checks the
# dashboard JSON, the Dockerfile's essentials, and that the manifests agree with the
# server's configuration (ports, drain vs. termination grace).
#
# Offline apart from PyPI: kubernetes-validate ships the schemas inside its wheel. The venv
# is made once under /var/tmp. hadolint is not on PyPI, so the Dockerfile gets only the
# checks in check_deploy.py. Usage: deploy/validate.sh [DIR to write the ConfigMap's TOML]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${MG_DEPLOY_VENV:-/var/tmp/multigrasp-deploy-venv}"
# Oldest: preStop `sleep` needs 1.30; newest: what this kubernetes-validate knows.
k8s_versions=(1.30.0 1.37.0)
if ! "$venv/bin/python" -c "import kubernetes_validate, yamllint, yaml" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check "kubernetes-validate==1.37.0" "yamllint==1.38.0"
fi

"$venv/bin/yamllint" --strict -c "$here/.yamllint" "$here"

mapfile -t manifests < <(find "$here/k8s" -name '*.yaml' | sort)
for v in "${k8s_versions[@]}"; do
  "$venv/bin/kubernetes-validate" --strict --quiet -k "$v" "${manifests[@]}"
done

"$venv/bin/python" "$here/check_deploy.py" "$here" "${1:-}"
echo "deploy: ${#manifests[@]} manifests valid against Kubernetes ${k8s_versions[*]}; YAML lint clean; consistency OK"
