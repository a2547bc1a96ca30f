#!/bin/bash
# make peers: the model-based peer (mbrl-lib's MBPO) in a virtual environment of its own,
# bench/peers/.venv-mbrl; its installed versions are written to bench/peers/mbrl-freeze.txt.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="$here/.venv-mbrl"
py="${PY:-python3}"
torch="${TORCH:-torch==2.13.0}"
"$py" -m venv "$venv"
"$venv/bin/pip" install -q --upgrade pip
"$venv/bin/pip" install -q "$torch" ${TORCH_INDEX:-}
"$venv/bin/pip" install -q --no-deps mbrl==0.2.0
grep -v '^mbrl==' "$here/requirements-mbrl.txt" | grep -v '^#' | xargs "$venv/bin/pip" install -q
"$venv/bin/python" -c "import mbrl.algorithms.mbpo, gymnasium, torch"
"$venv/bin/pip" freeze > "$here/mbrl-freeze.txt"
echo "built $venv; versions in $here/mbrl-freeze.txt"
