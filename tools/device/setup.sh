# Source on the GPU machine after the offline bundle's install.sh (see ../shared/gpu-bundle/README.md):
#   source .dev/pN/install.sh && source tools/device/setup.sh
# The project's packages live in mapped folders (pyproject's package-dir); without `pip install -e` on that machine
# they are linked under their import names instead. MuJoCo is told not to load EGL (nothing is rendered there).
mkdir -p /tmp/umi
ln -sfn "$PWD/robots" /tmp/umi/umi_robots
ln -sfn "$PWD/services/sim" /tmp/umi/umi_sim
ln -sfn "$PWD/services/odom" /tmp/umi/umi_odom
ln -sfn "$PWD/services/wbc" /tmp/umi/umi_wbc
ln -sfn "$PWD/services/policy_server" /tmp/umi/umi_policy
export PYTHONPATH="${PYTHONPATH:+$PYTHONPATH:}$PWD/src:/tmp/umi"
export MUJOCO_GL=glfw
