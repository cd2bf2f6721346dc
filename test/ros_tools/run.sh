#!/usr/bin/env bash
# Copyright 2026 The mcis_ros authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

# The checks of `make ros-test` with the real ROS tools, in a venv that holds the PyPI ROS 2
# wheels plus ros_overlay (launch, launch_testing, ros2cli, colcon, ament_copyright):
#   test/ros_tools/run.sh VENV OVERLAY_DIR
# 1. colcon build (build/, install/, log/ in the repo root; gitignored), 2. the launch_testing
# test, 3. the `ros2 launch` smoke test driven by the ros2 CLI, 4. colcon test with the ament
# linters (copyright, flake8, pep257), then colcon test-result. A skip counts as a failure here.
set -euo pipefail
venv="$(cd "${1:?usage: run.sh VENV OVERLAY_DIR}" && pwd)"
overlay="$(cd "${2:?usage: run.sh VENV OVERLAY_DIR}" && pwd)"
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

set +u  # the environment scripts read variables that may be unset
# shellcheck source=/dev/null
source "$overlay/env.sh" "$venv"
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" PYTHONUNBUFFERED=1
export MCIS_TEST_REQUIRE_ROS_TOOLS=1
GUARD_S=900  # a hang guard per step, far above what a slow host takes

echo "ros-test: 1/4 colcon build"
colcon build --base-paths . --build-base build --install-base install \
  --packages-select mcis_ros
set +u
# shellcheck source=/dev/null
source install/setup.bash
set -u

echo "ros-test: 2/4 launch_testing: test/ros/test_launch_scene.py"
timeout -k 30 "$GUARD_S" python -m pytest -p no:cacheprovider -q \
  test/ros/test_launch_scene.py

echo "ros-test: 3/4 ros2 launch smoke test: test/ros_tools/test_launch_smoke.py"
timeout -k 30 "$GUARD_S" python -m pytest -p no:cacheprovider -q -s \
  test/ros_tools/test_launch_smoke.py

echo "ros-test: 4/4 colcon test (ament_copyright, ament_flake8, ament_pep257)"
# Only the linters: `make test` runs the rest of test/ already.
timeout -k 30 "$GUARD_S" colcon test --base-paths . --build-base build --install-base install \
  --packages-select mcis_ros --return-code-on-test-failure \
  --pytest-args test/test_copyright.py test/test_flake8.py test/test_pep257.py
result="$(colcon test-result --test-result-base build/mcis_ros --verbose)"
echo "$result"
summary="$(echo "$result" | grep '^Summary:')"
case "$summary" in
  "Summary: 3 tests, 0 errors, 0 failures, 0 skipped") ;;
  *) echo "ros-test: colcon test: expected 3 linters run, none failed or skipped" >&2; exit 1 ;;
esac
echo "ros-test: passed"
