# mcis_ros: the two commands are `make demo` and `make test`; both set themselves up.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.mcis-setup-stamp
# Keep DDS discovery on this machine; tests pick their own ROS_DOMAIN_ID.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp
export PYTHONUNBUFFERED := 1

.PHONY: setup demo test lint bench clean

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

lint: setup
	$(PY) -m pytest test/test_flake8.py test/test_pep257.py test/test_core_no_ros.py

bench: setup
	$(PY) -m mcis_ros.cli.main bench all --out docs/performance.md

clean:
	rm -rf out build install log .pytest_cache
