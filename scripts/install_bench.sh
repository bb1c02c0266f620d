#!/bin/sh
# Install epcontrol with the benchmark extra (sfepy, pypardiso, pyamg) on a fresh machine.
#
#     sh scripts/install_bench.sh            # from the checkout, in the venv you want it in
#
# sfepy ships only a source archive for Linux, so pip builds it (a C compiler and CMake are
# needed, e.g. apt-get install build-essential cmake; a few minutes).  Its build needs
# scikit-build < 0.18 (benchmarks/build-constraints.txt) and, with CMake >= 4, the policy floor
# below.  Any further arguments go to pip (e.g. -e for an editable install).
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
export CMAKE_POLICY_VERSION_MINIMUM=3.5
py=${PYTHON:-python}
if "$py" -m pip install --help 2>/dev/null | grep -q -- "--build-constraint"; then
    exec "$py" -m pip install --build-constraint "$here/benchmarks/build-constraints.txt" "$@" "$here[bench]"
else  # pip < 25.3: constraints given in the environment also reach the isolated build
    PIP_CONSTRAINT="$here/benchmarks/build-constraints.txt" exec "$py" -m pip install "$@" "$here[bench]"
fi
