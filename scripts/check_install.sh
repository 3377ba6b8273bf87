#!/usr/bin/env bash
# The package as a user installs it: build the sdist and the wheel, `twine check` both, install the wheel
# (not editable) into a fresh virtual environment outside the checkout, and run the command line from there.
# A sub-package or data file left out of the wheel fails here, where the editable install of `make test`
# cannot see it.  Run by .ci/run after `make test`; `make check-install` runs it alone.
#
#   bash scripts/check_install.sh [PYTHON]     # PYTHON: the venv's python with build and twine (.venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
work=$(mktemp -d "${TMPDIR:-/tmp}/td-install.XXXXXX")
trap 'rm -rf "$work"' EXIT

echo "== build: sdist and wheel"
"$PY" -m build --no-isolation --outdir "$work/dist" . >"$work/build.log" 2>&1 || { cat "$work/build.log"; exit 1; }
"$PY" -m twine check --strict "$work"/dist/*
ls -l "$work"/dist

echo "== install the wheel into a fresh virtual environment"
python3 -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --disable-pip-version-check "$work"/dist/*.whl

echo "== run it from outside the checkout"
cd "$work"
export MPLBACKEND=Agg
td="$work/venv/bin/template-descriptor"
"$work/venv/bin/python" - <<'EOF'
import template_descriptor, pathlib, sys
where = pathlib.Path(template_descriptor.__file__).resolve()
assert "site-packages" in where.parts, f"imported from {where}, not from the installed wheel"
print("imported from", where.parent)
EOF
"$td" --version
"$work/venv/bin/python" -m template_descriptor --help >/dev/null
"$td" template list
"$td" demo | tee demo.txt
grep -q "^leave-one-out (%): NN" demo.txt
sample=$("$work/venv/bin/python" -c "import template_descriptor.sample as s, os; print(os.path.dirname(s.__file__))")
mkdir models && cp "$sample"/1.off "$sample"/2.off "$sample"/21.off "$sample"/22.off "$sample"/41.off "$sample"/42.off models/
"$td" index build models --out idx --template sphere --quiet
"$td" index info idx
"$td" query models/1.off --index idx --top 3 | tee query.txt
grep -qE "^ +2\. 2 +distance" query.txt   # its class mate, 2.off, is the nearest other model
echo "== the installed package works"
