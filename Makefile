# mcis_ros: the two commands are `make demo` and `make test`; both set themselves up.
# `make ros-test`: the same package checked by the real ROS tools (README, "ROS tools").
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.mcis-setup-stamp
ROS_OVERLAY ?= ../shared/ros_overlay
# Keep DDS discovery on this machine; tests pick their own ROS_DOMAIN_ID.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp
export PYTHONUNBUFFERED := 1

.PHONY: setup demo test ros-test lint bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: setup
	$(PY) -m mcis_ros.cli.main demo

test: setup
	$(PY) -m pytest test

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

lint: setup
	$(PY) -m pytest test/test_flake8.py test/test_pep257.py test/test_core_no_ros.py

bench: setup
	$(PY) -m mcis_ros.cli.main bench all --out docs/performance.md

clean:
	rm -rf out build install log .pytest_cache
