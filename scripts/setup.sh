#!/usr/bin/env bash
# Installs the system packages faceage needs (LAPACK/BLAS for nalgebra-lapack, dlib's landmark model) and the
# rustfmt/clippy components, when they are missing. Safe to run again.
set -euo pipefail
# libdlib-data: dlib's 68-point shape predictor for automatic landmarks (~63 MB download, ~97 MB installed).
packages=(libopenblas-dev liblapack-dev pkg-config libdlib-data)
missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  sudo_cmd=""
  [ "$(id -u)" -eq 0 ] || sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}" >/dev/null
fi
if command -v rustup >/dev/null 2>&1; then
  rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy >/dev/null 2>&1 || true
  rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt >/dev/null 2>&1 || true
fi
