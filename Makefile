# Set-up and entry points.  `make demo` runs the main job (mapping explore), `make test` the tests;
# both set up first.  `make statics` / `make locomotion` run the paper's static and locomotion studies.
PY        ?= python3
VENV      ?= .venv
BIN        = $(VENV)/bin
OUT       ?= out
APT_PKGS   = libusb-1.0-0 libgl1 libegl1 libosmesa6 libgl1-mesa-dri chromium
STAMP      = $(VENV)/.installed

.PHONY: setup system demo explore statics locomotion test clean

setup: system $(STAMP)

# Debian packages: open3d needs libusb, offscreen MuJoCo rendering needs EGL/OSMesa, the report test Chromium.
system:
	@missing=$$(for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing system packages: $$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else \
	    echo "missing system packages; run: sudo apt-get install -y $$missing" >&2; exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev,ray]'
	@touch $(STAMP)

# The main job: map a default cave by touch with the shipped recogniser -> out/explore/report.html
demo: setup explore

explore: setup
	MUJOCO_GL=egl $(BIN)/mapping explore --world cave --seed 0 --out $(OUT)/explore

statics: setup
	$(BIN)/simdata statics --out $(OUT)/statics

locomotion: setup
	MUJOCO_GL=egl $(BIN)/simdata locomotion --out $(OUT)/locomotion

test: setup
	MUJOCO_GL=egl $(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
