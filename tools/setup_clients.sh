#!/usr/bin/env bash
# Install the real clients the export and report tests open their files in (CI runs this):
# Blender (headless glTF and BVH import; its Debian build needs python3-numpy) and Chromium
# (headless rendering of report.html). Debian/Ubuntu packages, facts in
# ../shared/docs/real-clients.md. Does nothing when both are already installed.
set -euo pipefail
missing=()
command -v blender >/dev/null 2>&1 || missing+=(blender python3-numpy)
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
if [ "${#missing[@]}" -eq 0 ]; then
    exit 0
fi
sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        sudo_cmd=(sudo -n)
    else
        echo "setup_clients: ${missing[*]} missing and not root (no sudo); the client tests" \
             "will skip (fail under CI)" >&2
        exit 0
    fi
fi
echo "setup_clients: installing ${missing[*]} ..." >&2
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
