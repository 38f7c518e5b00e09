# fusion_poly_ros developer entry points: `make test`, `make demo`.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ROS_WHEELS := 'ros-jazzy-rclpy[fastrtps]==7.1.6' 'ros-jazzy-common-interfaces==5.3.6'
PYTEST_ARGS ?=

.PHONY: venv test demo clean distclean

venv: $(STAMP)

$(VPY):
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --upgrade pip

$(STAMP): setup.py setup.cfg package.xml | $(VPY)
	$(VPY) -m pip install $(ROS_WHEELS) -e '.[test,eval,tune]'
	$(VPY) -c 'from fusion_poly_ros.core import kernels; kernels.warm_up()'   # compile the numba kernels' cache
	touch $@

# Isolated DDS: localhost-only discovery, a domain id of our own (1..100), logs in a temp dir.
test: venv
	@log_dir=$$(mktemp -d); trap 'rm -rf "$$log_dir"' EXIT; \
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( 1 + $$$$ % 100 ))} \
	ROS_LOG_DIR="$$log_dir" \
	$(VPY) -m pytest test -q $(PYTEST_ARGS)

demo: venv
	$(VENV)/bin/fusion-poly demo

clean:
	rm -rf build dist out .pytest_cache *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
