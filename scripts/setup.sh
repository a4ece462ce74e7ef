#!/usr/bin/env bash
# Set up dt_gym in ./.venv on a fresh machine.
#   bash scripts/setup.sh          core: torch (CPU wheel first), dt_gym, PyBullet tasks, training, refiner
#   bash scripts/setup.sh --all    + ManiSkill 3 (mani-skill==3.0.1), the CPU Vulkan driver it needs, dev tools
set -euo pipefail
cd "$(dirname "$0")/.."
ALL=0
[ "${1:-}" = "--all" ] && ALL=1
PY=${PYTHON:-python3}

if [ "$ALL" = 1 ] && command -v apt-get >/dev/null 2>&1; then
  # SAPIEN (ManiSkill) needs a Vulkan device even in state mode. On CPU, Mesa >= 25 lavapipe works; Debian 12's
  # own Mesa 22 lacks descriptorBindingPartiallyBound, so take it from bookworm-backports.
  SUDO=""; [ "$(id -u)" != 0 ] && SUDO="sudo"
  . /etc/os-release
  if [ "${VERSION_CODENAME:-}" = bookworm ] && [ ! -f /etc/apt/sources.list.d/bookworm-backports.sources ]; then
    printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
      | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null
  fi
  $SUDO apt-get update -qq
  if [ "${VERSION_CODENAME:-}" = bookworm ]; then
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers
  else
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers
  fi
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libvulkan1
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# The CPU build of torch first: otherwise a dependency pulls a multi-GB CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0"
if [ "$ALL" = 1 ]; then
  .venv/bin/python -m pip install -q -e ".[all]"
else
  .venv/bin/python -m pip install -q -e .
fi
.venv/bin/python -c "import dt_gym; print('dt_gym', dt_gym.__version__, 'with', len(dt_gym.ENV_IDS), 'env ids')"
