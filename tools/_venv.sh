# Sourced by tools/run and tools/test: make sure .venv in the checkout exists and holds the
# project (editable) with the extras named in $STEREOTRAV_EXTRAS. Re-installs only when
# pyproject.toml changed since the last install, so repeated runs start fast.
set -euo pipefail
top="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${STEREOTRAV_VENV:-$top/.venv}"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
if [ ! -x "$venv/bin/python" ]; then
    echo "tools: creating virtualenv $venv" >&2
    "$py" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --upgrade pip
fi
stamp="$venv/.stereotrav-installed-${STEREOTRAV_EXTRAS:-base}"
if [ ! -f "$stamp" ] || [ "$top/pyproject.toml" -nt "$stamp" ]; then
    echo "tools: installing stereotrav[${STEREOTRAV_EXTRAS:-}] into $venv" >&2
    spec="$top"
    [ -n "${STEREOTRAV_EXTRAS:-}" ] && spec="$top[$STEREOTRAV_EXTRAS]"
    "$venv/bin/python" -m pip install --quiet -e "$spec"
    touch "$stamp"
fi
export PATH="$venv/bin:$PATH"
