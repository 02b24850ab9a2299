# Two entry points for a fresh machine: `make demo` (install + run the main job) and `make test` (lint + tests).
# Both build .venv in the repo; torch==2.13.0 (CPU build) is installed before anything that pulls torch in.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false

# ROS 1 from Debian for the node and its tests (no rclpy exists on these machines). The venv reaches
# /usr/lib/python3/dist-packages through a .pth file, appended after its own site-packages.
ROS_DEBS := ros-core python3-rospy python3-tf2-ros python3-sensor-msgs python3-geometry-msgs \
	python3-nav-msgs python3-std-srvs python3-std-msgs python3-visualization-msgs

# Debian packages for the viz tests and commands: headless Chromium screenshots the show-map page,
# ffmpeg writes `vlmgloc replay --out run.mp4`. Without them those tests skip with a message.
VIZ_DEBS := chromium ffmpeg
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: install system-deps demo reproduce test lint format bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	$(PIP) install torch==2.13.0
	$(PIP) install -e ".[all]"
	touch $(STAMP)

install: $(STAMP)

system-deps: $(STAMP)
	@dpkg -s $(ROS_DEBS) $(VIZ_DEBS) >/dev/null 2>&1 || { $(SUDO) apt-get update && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends $(ROS_DEBS) $(VIZ_DEBS); }
	@echo /usr/lib/python3/dist-packages > "$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/debian-ros.pth"
	@$(PY) -c 'import rospy, tf2_ros' && echo "ROS 1 (Debian) reachable from $(VENV)"

# The newcomer demo: compact worlds, every method, a kidnap set, the replay GIFs (docs/demo.md: what it runs, measured times).
demo: $(STAMP)
	$(VENV)/bin/vlmgloc demo --out out/demo

# The paper's protocol: full-size worlds, 20 trajectories x 5 seeds per row, the LoRA paper row, every
# ablation; the threshold sweep of Appendix E is in each results.json (hours on 2 cores).
reproduce: $(STAMP)
	$(VENV)/bin/vlmgloc demo --full --ablations all --out out/reproduce

# The linters first (a lint failure fails the run before the slow part), then the whole suite.
test: $(STAMP) lint system-deps
	$(PY) -m pytest -q -n 2 -p no:cacheprovider tests

# ruff (pyflakes, isort, bugbear, pyupgrade), ruff format and mypy (strict over src/vlmgloc), configured in pyproject.toml.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(PY) benchmarks/bench_raycast.py
	$(PY) benchmarks/bench_filter.py --quick

clean:
	rm -rf $(VENV) out .pytest_cache
