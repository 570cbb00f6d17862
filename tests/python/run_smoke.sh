#!/usr/bin/env bash
# Creates (once) a virtual environment with grpcio-tools, generates Python stubs from
# proto/, and runs smoke_client.py against the server at $1.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
# Not MULTIGRASP_*: the server reads every MULTIGRASP_* variable as configuration and
# refuses unknown keys.
venv="${SMOKE_PY_VENV:-/var/tmp/multigrasp-py-venv}"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import grpc_tools, grpc_health, grpc_reflection" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check \
    "grpcio==1.76.*" "grpcio-tools==1.76.*" "grpcio-health-checking==1.76.*" "grpcio-reflection==1.76.*"
fi
gen="$(mktemp -d)"
trap 'rm -rf "$gen"' EXIT
"$venv/bin/python" -m grpc_tools.protoc -I "$root/proto" --python_out="$gen" --grpc_python_out="$gen" \
  "$root/proto/multigrasp/v1/planner.proto"
touch "$gen/multigrasp/__init__.py" "$gen/multigrasp/v1/__init__.py"
exec "$venv/bin/python" "$here/smoke_client.py" "$1" "$gen"
