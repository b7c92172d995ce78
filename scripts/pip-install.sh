#!/usr/bin/env bash
# pip install with patience: the wheels are large (open3d 400 MB, depthai, torch's deps) and a
# registry download that breaks mid-file must not fail a fresh environment. pip resumes a broken
# download itself (--resume-retries); when even that gives up, the whole install is tried again
# after a pause, since pip keeps what finished in its cache.
# Usage: scripts/pip-install.sh PYTHON PIP-INSTALL-ARGS...
set -uo pipefail
python=$1; shift
attempts=4
# the venv's first pip (ensurepip's) predates --resume-retries; the upgraded one has it
resume=()
"$python" -m pip install --help 2>/dev/null | grep -q -- --resume-retries && resume=(--resume-retries 30)
for ((i = 1; i <= attempts; i++)); do
  "$python" -m pip install -q --retries 10 "${resume[@]}" "$@" && exit 0
  ((i < attempts)) || break
  echo "agrihil: pip install $* failed (attempt $i of $attempts); retrying in $((20 * i)) s" >&2
  sleep $((20 * i))
done
echo "agrihil: pip install $* failed $attempts times; check the network or the registry, then rerun make" >&2
exit 1
