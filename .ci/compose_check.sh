#!/usr/bin/env bash
# Validates docker-compose.yml without a Docker engine (`config` needs none)
# and checks that the stack runs the same commands the tests start:
#   * `docker compose config` (or Debian's `docker-compose config`, installed
#     with apt when neither is present) accepts the file with the defaults,
#     with .env.example, and with every profile;
#   * the worker services run exactly the `rq worker` arguments that
#     harness/workers.py (and service/serve.py, when it builds one) starts;
#   * the API runs the `service.app:create_app` factory the API tests serve;
#   * every variable the file interpolates is documented in .env.example, and
#     every SELFSAMPLE_* one is a field of worker.settings.Settings;
#   * Redis keeps AOF + noeviction on a volume, the GPU worker reserves a GPU,
#     and the worker service can be scaled (no container_name, no host port).
# Usage: bash .ci/compose_check.sh   (PYTHON=... to pick the interpreter)
set -euo pipefail
cd "$(dirname "$0")/.."

if docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null 2>&1; then
    COMPOSE=(docker-compose)
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "compose_check: no compose found; installing Debian's docker-compose" >&2
    export DEBIAN_FRONTEND=noninteractive
    install=(apt-get install -y -qq --no-install-recommends docker-compose)
    if ! "${install[@]}" >/dev/null 2>&1; then
        apt-get update -qq >/dev/null 2>&1 || true
        "${install[@]}" >/dev/null \
            || { echo "compose_check: could not install docker-compose with apt-get" >&2; exit 1; }
    fi
    COMPOSE=(docker-compose)
else
    echo "compose_check: need 'docker compose' or 'docker-compose' (apt-get install docker-compose)" >&2
    exit 1
fi

if [ -n "${PYTHON:-}" ]; then
    PY="$PYTHON"
elif [ -x .venv/bin/python ]; then
    PY=.venv/bin/python
else
    PY=python3
fi

# An empty env file stands for "nothing set" (a developer's own .env is ignored).
no_env="$(mktemp)"
resolved="$(mktemp)"
trap 'rm -f "$no_env" "$resolved"' EXIT

echo "compose_check: validating docker-compose.yml with: ${COMPOSE[*]} ($("${COMPOSE[@]}" version 2>/dev/null | head -n1))"
for env_file in "$no_env" .env.example; do
    "${COMPOSE[@]}" --env-file "$env_file" config -q
    "${COMPOSE[@]}" --env-file "$env_file" --profile gpu --profile s3 config -q
done

# The resolved file (defaults applied, every profile) as JSON for the checks.
if [ "${COMPOSE[0]}" = docker ] && "${COMPOSE[@]}" config --help 2>/dev/null | grep -q -- '--format'; then
    "${COMPOSE[@]}" --env-file "$no_env" --profile gpu --profile s3 config --format json >"$resolved"
else
    # Debian's docker-compose runs on python3-yaml, so that python can convert.
    "${COMPOSE[@]}" --env-file "$no_env" --profile gpu --profile s3 config \
        | /usr/bin/python3 -c 'import json, sys, yaml; json.dump(yaml.safe_load(sys.stdin), sys.stdout)' >"$resolved"
fi

"$PY" - "$resolved" <<'PY'
import ast
import json
import re
import sys
from pathlib import Path

config = json.loads(Path(sys.argv[1]).read_text())
services = config["services"]
problems: list[str] = []


def rq_argument_lists(path: Path) -> list[list[str]]:
    """The `rq worker ...` arguments of every list literal naming worker.rqconfig."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, (ast.List, ast.Tuple)):
            continue
        words = [e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
        if "worker.rqconfig" in words and "worker" in words:
            found.append(words[words.index("worker"):])
    return found


# 1. The worker command: the one the tests start, and `selfsample serve`.
test_commands = rq_argument_lists(Path("harness/workers.py"))
if not test_commands:
    problems.append("harness/workers.py starts no `rq worker -c worker.rqconfig ...` command")
serve = Path("service/serve.py")
serve_commands = rq_argument_lists(serve) if serve.exists() else []
for name in ("worker", "gpu-worker"):
    command = services[name].get("command") or []
    if command[:1] != ["rq"]:
        problems.append(f"{name}: command is not the standard `rq worker`: {command}")
        continue
    for origin, expected in [("harness/workers.py", c) for c in test_commands] + [
        ("service/serve.py", c) for c in serve_commands
    ]:
        if command[1:] != expected:
            problems.append(f"{name}: runs `rq {' '.join(command[1:])}` but {origin} starts `rq {' '.join(expected)}`")
    test = services[name].get("healthcheck", {}).get("test", [])
    if test[:3] == ["CMD", "python", "-c"]:
        try:
            compile(test[3], f"{name} healthcheck", "exec")
        except SyntaxError as exc:
            problems.append(f"{name}: healthcheck is not valid Python: {exc}")

# 2. The API: the image's CMD unless compose overrides it.
api_command = services["api"].get("command")
if not api_command:
    cmd_line = re.search(r"^CMD\s+(\[.*\])\s*$", Path("Dockerfile").read_text(), re.M)
    api_command = json.loads(cmd_line.group(1)) if cmd_line else []
if "service.app:create_app" not in api_command or "--factory" not in api_command:
    problems.append(f"api: does not serve the service.app:create_app factory: {api_command}")
if "from service.app import create_app" not in Path("harness/api.py").read_text():
    problems.append("harness/api.py no longer serves service.app.create_app")
try:
    from service.app import create_app  # noqa: F401  (the factory uvicorn loads)
except Exception as exc:
    problems.append(f"api: service.app:create_app does not import: {exc!r}")

# 3. Variables: documented, and real settings.
compose_text = Path("docker-compose.yml").read_text()
example = set(re.findall(r"^([A-Z][A-Z0-9_]*)=", Path(".env.example").read_text(), re.M))
for var in sorted(set(re.findall(r"\$\{([A-Z][A-Z0-9_]*)", compose_text))):
    if var not in example:
        problems.append(f".env.example does not document {var}, which docker-compose.yml reads")
from worker.settings import Settings

fields = set(Settings.model_fields)
for var in sorted(example | set(re.findall(r"\b(SELFSAMPLE_[A-Z0-9_]+)", compose_text))):
    if var.startswith("SELFSAMPLE_") and var.removeprefix("SELFSAMPLE_").lower() not in fields:
        problems.append(f"{var} is not a field of worker.settings.Settings")

# 4. Redis persistence, the GPU reservation, scalable workers.
redis_command = " ".join(services["redis"].get("command") or [])
for flag in ("--appendonly yes", "--maxmemory-policy noeviction"):
    if flag not in redis_command:
        problems.append(f"redis: command lacks `{flag}`")
def mounts_data(volume) -> bool:
    if isinstance(volume, dict):  # long syntax
        return volume.get("target") == "/data"
    return str(volume).split(":")[1:2] == ["/data"]  # "name:/data[:rw]"


if not any(mounts_data(v) for v in services["redis"].get("volumes", [])):
    problems.append("redis: /data is not on a volume")
devices = (services["gpu-worker"].get("deploy", {}).get("resources", {})
           .get("reservations", {}).get("devices", []))
if not any("gpu" in d.get("capabilities", []) for d in devices):
    problems.append("gpu-worker: reserves no GPU")
if "gpu" not in services["gpu-worker"].get("profiles", []):
    problems.append("gpu-worker: not behind the gpu profile")
if "s3" not in services.get("minio", {}).get("profiles", []):
    problems.append("minio: missing or not behind the s3 profile")
worker = services["worker"]
if "container_name" in worker or worker.get("ports"):
    problems.append("worker: container_name or host ports stop `--scale worker=N`")

if problems:
    print("compose_check: FAILED", *problems, sep="\n  ", file=sys.stderr)
    sys.exit(1)
print(f"compose_check: OK: {len(services)} services; workers run `{' '.join(services['worker']['command'])}`, "
      f"as harness/workers.py and service/serve.py start it; api runs `{' '.join(api_command)}`")
PY
