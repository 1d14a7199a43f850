# tcsfm_ros developer entry points. Everything runs from the virtual environment in .venv.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# torch is pinned and installed first: this resolves to the local CPU wheel, where an unpinned
# torch would pull a multi-GB CUDA build.
TORCH_PIN := torch==2.13.0

.PHONY: venv test demo clean

venv: $(STAMP)

$(VPY):
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --upgrade pip

# The optional inference backends (onnx, openvino extras) are installed too, so that the suite
# checks their numerics; the package itself never needs them.
$(STAMP): $(VPY) setup.py setup.cfg package.xml
	$(VPY) -m pip install '$(TORCH_PIN)'
	$(VPY) -m pip install -e '.[ros,dev,onnx,openvino]'
	touch $@

# DDS sends discovery traffic on every interface, so the whole test run happens inside a
# loopback-only network namespace with its own ROS_DOMAIN_ID (100..199, from the shell's pid).
test: venv
	unshare -rn sh -c 'ip link set lo up && \
		ROS_DOMAIN_ID=$$(( $$$$ % 100 + 100 )) RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
		$(VPY) -m pytest -q test'

# The demo talks DDS (vo_node as its own process, the bag played into it): like the tests it
# runs in a loopback-only network namespace, with its own ROS_DOMAIN_ID (200..229 from the
# shell's pid; Fast DDS allows 0..232). tcsfm demo itself knows nothing of namespaces.
# Options: make demo DEMO_ARGS='--model PATH --frames 300' DEMO_DOMAIN_ID=7
DEMO_ARGS ?=
DEMO_DOMAIN_ID ?= $$(( $$$$ % 30 + 200 ))
demo: venv
	unshare -rn sh -c 'ip link set lo up && \
		ROS_DOMAIN_ID=$(DEMO_DOMAIN_ID) RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
		$(VENV)/bin/tcsfm demo --out out/demo $(DEMO_ARGS)'

# Benchmarks: writes benchmarks/results.{json,md}. tcsfm bench runs its ROS 2 section (vo_node
# over DDS) in its own loopback-only namespace (unshare -rn, ROS_DOMAIN_ID 93); the rest is
# ROS-free. Its accuracy section tracks the KITTI excerpts of BENCH_DATA (the test-data folder
# next to the checkout by default). Run it on an otherwise idle machine.
# Options: make bench BENCH_ARGS='--quick' BENCH_DATA=/path/to/data
BENCH_ARGS ?=
BENCH_DATA ?= ../shared/data
.PHONY: bench
bench: venv
	$(VENV)/bin/tcsfm bench --data $(BENCH_DATA) $(BENCH_ARGS)

clean:
	rm -rf build install log out *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +
