#!/usr/bin/env bash
# One-command set-up: system packages (Vulkan on the CPU), the virtual environment, the project.
# Idempotent and quiet once done; `make setup` runs it, and `make demo` / `make test` run that first.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { echo "setup: $*"; }
as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

# SAPIEN renders on the CPU only through lavapipe >= 24.3 (older builds lack
# VK_KHR_external_semaphore_fd). Debian 12 ships 22.x; bookworm-backports has a new one.
need_mesa() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -z "$v" ] && return 0
  dpkg --compare-versions "$v" lt 24.3 && return 0
  return 1
}

if command -v dpkg-query >/dev/null 2>&1 && need_mesa; then
  debian=$(cut -d. -f1 /etc/debian_version 2>/dev/null || echo "")
  if [ "$debian" = "12" ]; then
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      log "adding bookworm-backports to apt sources"
      as_root tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
    fi
    log "installing mesa-vulkan-drivers (lavapipe) from bookworm-backports"
    as_root apt-get update -qq >/dev/null 2>&1 || true
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports \
      mesa-vulkan-drivers libvulkan1 >/dev/null
  else
    log "installing mesa-vulkan-drivers (lavapipe)"
    as_root apt-get update -qq >/dev/null 2>&1 || true
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
  fi
  if need_mesa; then
    echo "setup: mesa-vulkan-drivers >= 24.3 is required for CPU rendering and could not be installed" >&2
    exit 1
  fi
fi

PY=${PYTHON:-python3}
stamp=.venv/.setup-stamp
if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$PY" -m venv .venv
fi
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  log "installing Python packages into .venv (log: .venv/setup.log)"
  pip_log=.venv/setup.log
  : >"$pip_log"
  pip() { .venv/bin/python -m pip install -q --disable-pip-version-check "$@" >>"$pip_log" 2>&1 \
          || { tail -n 40 "$pip_log" >&2; echo "setup: pip install $* failed" >&2; exit 1; }; }
  # Pinned first: the CPU build lies on this machine's disk; an unpinned torch pulls a CUDA build.
  pip "torch==2.13.0"
  pip -e ".[dev]"
  touch "$stamp"
fi
