#!/usr/bin/env bash
# System programs the test suite drives for real: a Mosquitto broker (the MQTT tests start their
# own on a free port) and a headless Chromium (the operator-page test). Installed from Debian's
# packages when missing, so `make test` needs nothing else on a fresh machine.
set -uo pipefail
missing=()
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then missing+=(mosquitto); fi
if ! command -v chromium >/dev/null 2>&1; then missing+=(chromium); fi
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "warning: ${missing[*]} missing and cannot be installed here (needs root and apt-get); the tests that need them will fail" >&2
  exit 0
fi
echo "installing ${missing[*]} (Debian packages) for the test suite" >&2
apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null \
  || echo "warning: could not install ${missing[*]}" >&2
