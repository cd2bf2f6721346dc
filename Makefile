# mcis_ros: the two commands are `make demo` and `make test`; both set themselves up.
# `make ros-test`: the same package checked by the real ROS tools (README, "ROS tools").
# `make test-jazzy`: the ROS tests again on the ROS 2 Jazzy wheels (README, "Jazzy and Kilted").
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.mcis-setup-stamp
JAZZY_VENV ?= .venv-jazzy
JAZZY_PY := $(JAZZY_VENV)/bin/python
JAZZY_STAMP := $(JAZZY_VENV)/.mcis-setup-stamp
ROS_OVERLAY ?= ../shared/ros_overlay
# Keep DDS discovery on this machine; tests pick their own ROS_DOMAIN_ID.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp
export PYTHONUNBUFFERED := 1

.PHONY: setup demo test test-hog ros-test test-jazzy lint bench clean

setup: $(STAMP)

$(STAMP): requirements.txt requirements-common.txt setup.py setup.cfg
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: setup
	$(PY) -m mcis_ros.cli.main demo

test: setup
	$(PY) -m pytest test

# The tests beside two busy processes (mcis_ros/bench/hog.py): no test may need the cores.
test-hog: setup
	$(PY) -m mcis_ros.bench.hog 2 $(PY) -m pytest test

# Builds with colcon and runs the launch test, a `ros2 launch` smoke test and colcon test's
# linters (test/ros_tools/run.sh) where ros_overlay is beside the repo. It sets the venv up
# only where it has never been (an existing venv, VENV=..., is used as it is).
ros-test:
	@if [ ! -x $(ROS_OVERLAY)/install.sh ]; then \
	  echo 'ros-test: skipped: $(ROS_OVERLAY) not found (the ROS launch system, launch_testing and ros2cli come from it here; on a ROS install run colcon directly)'; \
	  exit 0; \
	fi; \
	set -e; \
	test -f $(STAMP) || $(MAKE) --no-print-directory setup; \
	$(ROS_OVERLAY)/install.sh $(VENV); \
	test/ros_tools/run.sh $(VENV) $(ROS_OVERLAY)

# The Jazzy leg: JAZZY_VENV holds the ROS 2 Jazzy wheels (requirements-jazzy.txt) and takes
# the rest (torch, numpy, ...) from VENV through links that come after its own packages on
# sys.path (test/jazzy/share_venv.py); test/jazzy/check_env.py checks that rclpy, the messages
# and their libraries are Jazzy's, and prints the rclpy version, before the ROS tests run. Like
# ros-test, it sets VENV up only where it has never been. The wheels' bootstrap re-executes
# python with LD_LIBRARY_PATH for its own venv, unless an outer one marked it done.
test-jazzy:
	@test -f $(STAMP) || $(MAKE) --no-print-directory setup
	@if [ $(STAMP) -nt $(JAZZY_STAMP) ]; then rm -f $(JAZZY_STAMP); fi  # VENV changed: share again
	@$(MAKE) --no-print-directory $(JAZZY_STAMP)
	env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE $(JAZZY_PY) test/jazzy/check_env.py
	env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE $(JAZZY_PY) -m pytest test/ros test/test_light_processes.py

# Not on $(STAMP) as a prerequisite: make would then set VENV up again.
$(JAZZY_STAMP): requirements-jazzy.txt requirements-common.txt setup.py setup.cfg \
		test/jazzy/share_venv.py
	@test -x $(JAZZY_PY) || $(PYTHON) -m venv $(JAZZY_VENV)
	$(PY) test/jazzy/share_venv.py requirements-common.txt $(JAZZY_VENV)
	$(JAZZY_PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(JAZZY_PY) -m pip install --quiet -r requirements-jazzy.txt \
	  -c $(JAZZY_VENV)/main-venv-constraints.txt
	$(JAZZY_PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(JAZZY_STAMP)

lint: setup
	$(PY) -m pytest test/test_flake8.py test/test_pep257.py test/test_core_no_ros.py

bench: setup
	$(PY) -m mcis_ros.cli.main bench all --out docs/performance.md

clean:
	rm -rf out build install log .pytest_cache
