#!/usr/bin/env bash
# Make sure the system libraries that open3d and depthai load at import time are present.
# Installs them with apt-get when running as root on Debian/Ubuntu; otherwise says what to install.
set -euo pipefail
missing=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib 'libusb-1.0.so.0' || missing+=(libusb-1.0-0)
have_lib 'libgomp.so.1' || missing+=(libgomp1)
# the simulated camera renders through EGL; Mesa's llvmpipe does it on the CPU
have_lib 'libEGL.so.1' || missing+=(libegl1)
have_lib 'libEGL_mesa.so.0' || missing+=(libegl-mesa0)
ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1 || missing+=(libgl1-mesa-dri)
((${#missing[@]} == 0)) && exit 0
if [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
  echo "agrihil: installing system packages: ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
else
  echo "agrihil: missing system packages; install them first: sudo apt-get install ${missing[*]}" >&2
  exit 1
fi
