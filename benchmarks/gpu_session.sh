#!/usr/bin/env bash
# benchmarks/gpu_session.py on a GPU host without a package index: the wheels it needs installed first.
#
#   bash benchmarks/gpu_session.sh auto pbt_pairs            # these parts, in order (--list names them all)
#   bash benchmarks/gpu_session.sh -- "python3 benchmarks/x.py ..."   # ad-hoc commands
#
# .whl/ (brax, mujoco, mujoco-mjx, gymnax, gymnasium, trimesh, ml-collections, jaxopt, glfw, pyopengl,
# farama-notifications) and .whl_nb/ (nbclient, ipykernel and their needs, for the notebooks) go into /tmp/site;
# .whl_rejax/ (rejax, gymnax 0.0.9, distrax, tfp-nightly, dm-tree, gast, decorator, cloudpickle) into /tmp/rejax_site, used only
# by rejax_td3.py. A later call on the warm machine keeps what the first installed. benchmarks/RESULTS.md, "Wheels",
# says how to download them.
set -uo pipefail
install() {  # install FOLDER TARGET
    [ -d "$1" ] || return 0
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$2" "$1"/*.whl || exit 1
}
install .whl /tmp/site
install .whl_nb /tmp/site
install .whl_rejax /tmp/rejax_site
[ -d /tmp/site ] && export PYTHONPATH="/tmp/site:$PWD"
exec python3 benchmarks/gpu_session.py "$@"
