#!/usr/bin/env bash
# Container engine for the tests that run the image, compose.yaml and deploy/k8s for real
# (tests/deploy/test_compose_run.py, tests/deploy/test_k8s_run.py; both marked slow). Installs
# Debian's podman, runc, docker-compose, debootstrap and the dnsname CNI plugin (kubectl comes from kubernetes-client), then
# builds the three images the tests use, or finds them cached: a python:3.11-slim stand-in made with
# debootstrap, the project's image from the Dockerfile, an eclipse/zenoh:1.10.2 stand-in
# (tests/deploy/containers.py says why). Changes no global container configuration. Needs root.
set -euo pipefail
cd "$(dirname "$0")/.."
missing=()
for cmd in podman runc docker-compose debootstrap; do
  command -v "$cmd" >/dev/null 2>&1 || [ -x "/usr/sbin/$cmd" ] || missing+=("$cmd")
done
# the dnsname CNI plugin: service-name DNS on podman's bridge networks (compose's zenoh-router)
[ -e /usr/lib/cni/dnsname ] || missing+=(dnsname)
if [ "${#missing[@]}" -gt 0 ]; then
  apt-get update -qq
  # --no-install-recommends: docker-compose would otherwise bring docker.io along
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends podman runc docker-compose debootstrap \
    golang-github-containernetworking-plugin-dnsname
fi
if [ "${1:-}" != "--no-build" ]; then
  "${PYTHON:-.venv/bin/python}" -m tests.deploy.containers build
fi
