# Two commands do everything on a fresh machine (Debian 12, Python 3.11, pip, gcc, cmake):
#   make demo   -- the main job on the embedded default
#   make test   -- the test suite
#   make nodes  -- server, plant and recorder started by hand (Ctrl-C stops them);
#                  STIMULATION=1 [ARMED=1] [DEVICE=1]: with the stimulation chain
# Each creates what it needs when missing: the venv in .venv/ (pinned by
# requirements/constraints.txt) and the colcon build in install/.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
STAMP_VENV := $(VENV)/.installed
STAMP_BUILD := install/.built
# DDS stays on loopback; every run on a domain of its own (override: make test ROS_DOMAIN_ID=7).
ROS_DOMAIN_ID ?= 42
RUN := source tools/ros_env.sh && export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$(ROS_DOMAIN_ID) MPLBACKEND=Agg &&

.PHONY: demo test nodes bench reproduce montecarlo venv build link clean ros2-tools

# Jazzy's `ros2` CLI and `launch` for the tests that drive the package with them (ros2 launch,
# ros2 service call, ros2 action send_goal), installed beside the venv from the shared folder
# when it is there (never a package dependency: a ROS installation has them).
ROS2_TOOLS_SOURCE ?= $(firstword $(wildcard ../shared/ros2-tools /work/shared/ros2-tools))
ROS2_TOOLS := build/ros2-tools/setup.bash

$(STAMP_VENV): requirements/venv.txt requirements/constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --disable-pip-version-check -q -r requirements/venv.txt -c requirements/constraints.txt
	touch $@

$(STAMP_BUILD): $(STAMP_VENV) package.xml setup.py setup.cfg $(shell find msg_defs config launch elbow_motor_program -type f -not -name '*.pyc')
	ROS_DOMAIN_ID=$(ROS_DOMAIN_ID) tools/build_ros.sh
	# the planner's NLP functions compiled for the default grid (kept in ~/.cache when unchanged;
	# its windowed variant for the planner's second start);
	# without them (no gcc) the planner evaluates on CasADi's virtual machine
	$(RUN) python -m elbow_motor_program.apps.cli compile --variants rest stop || echo "make: no compiled NLP functions (see above); the planner runs without them"
	# and the closed loop's small grid: replans and planned stops (ClosedLoopSettings)
	$(RUN) python -m elbow_motor_program.apps.cli compile --intervals 40 --variants rest stop || echo "make: no compiled NLP functions for the closed loop's grid"
	touch $@

venv: $(STAMP_VENV)
build: $(STAMP_BUILD)
# The installed packages importable from anywhere in the venv (a .pth; see tools/link_venv.py).
link: $(STAMP_BUILD)
	$(VENV)/bin/python tools/link_venv.py

demo: link
	$(RUN) python -m elbow_motor_program.apps.demo

$(ROS2_TOOLS): $(STAMP_VENV)
	$(ROS2_TOOLS_SOURCE)/install.sh $(VENV) build/ros2-tools >/dev/null
ros2-tools: $(ROS2_TOOLS)

# The suite: one serial pytest by default (TEST_WORKERS=1, what CI runs: reliable on two busy
# cores). TEST_WORKERS=2 runs it in two phases, about 3.5-3.8 min instead of 6.5 on this machine:
# every test but the realtime ones on pytest-xdist workers (whole files per worker, the longest
# files first: tests/conftest.py's LONGEST_FIRST; each worker has its own share of the ROS
# domains, elbow_motor_program/testing.py), then the realtime tests (pytest.ini) alone; both
# phases always run, the status is the first failure's. Not the default: on a fresh clone one
# wall-clock chain test (ros2 action send_goal) failed beside the other worker's process starts.
TEST_WORKERS ?= 1
PYTEST := PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 python -m pytest -p pytest_timeout -q --durations=15
test: link $(if $(ROS2_TOOLS_SOURCE),ros2-tools)
	$(RUN) ruff check elbow_motor_program tests benchmarks
	$(RUN) if [ $(TEST_WORKERS) -le 1 ]; then $(PYTEST) tests; else status=0; \
	    $(PYTEST) -p xdist -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not full and not realtime" tests || status=$$?; \
	    $(PYTEST) -m "realtime and not full" tests || { code=$$?; [ $$status -ne 0 ] || status=$$code; }; \
	    exit $$status; fi

# make nodes STIMULATION=1 [ARMED=1] [DEVICE=1]: with the stimulation chain (tools/run_nodes.sh)
nodes: link
	ROS_DOMAIN_ID=$(ROS_DOMAIN_ID) tools/run_nodes.sh $(if $(STIMULATION),--stimulation) \
	    $(if $(ARMED),--armed) $(if $(DEVICE),--device)

bench: $(STAMP_BUILD)
	$(RUN) python benchmarks/bench_planner.py
	$(RUN) python benchmarks/bench_plant.py
	$(RUN) python benchmarks/bench_scaling.py
	$(RUN) python benchmarks/bench_recording.py
	$(RUN) python benchmarks/bench_stimulation.py
	$(RUN) python benchmarks/bench_service.py
	$(RUN) python benchmarks/bench_closed_loop.py
	$(RUN) python benchmarks/bench_execute.py

reproduce: $(STAMP_BUILD)
	$(RUN) python -m elbow_motor_program.apps.cli reproduce --out docs --monte-carlo docs/monte_carlo.jsonl
	$(RUN) python -m pytest -q -m full tests/test_reproduction_full.py

# The Monte Carlo over the open parameters the report quotes (resumable; about 7 min on 2 cores).
montecarlo: $(STAMP_BUILD)
	$(RUN) python -m elbow_motor_program.apps.cli montecarlo --samples 64 --out docs/monte_carlo.jsonl

clean:
	rm -rf build install log
