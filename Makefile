# Two commands on a fresh machine: `make demo` and `make test`.
# The virtualenv lives outside the clone, keyed by the lock file's hash, so fresh clones (CI)
# reuse it and pip's wheel cache keeps a rebuild to a few minutes.
SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
# pip warns about every package for the extra local indexes some machines configure but lack.
PIP_QUIET := 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
.DEFAULT_GOAL := help

LOCK_HASH := $(shell sha256sum requirements.lock | cut -c1-12)
VENV ?= $(HOME)/.cache/srpo-lerobot/venv-$(LOCK_HASH)
PY := $(VENV)/bin/python
# python3.12 from PATH, else a pyenv-installed 3.12 (pyenv's shim may exist without a 3.12 active).
PYTHON312 ?= $(shell for p in python3.12 $(HOME)/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do \
	$$p -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1 && { echo $$p; break; }; done)

export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
TEST_ENV := HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 TRANSFORMERS_OFFLINE=1 WANDB_MODE=disabled
PYTEST_ARGS ?=

.PHONY: help venv sysdeps demo test bench lint format lock clean-venv

help:
	@echo "make demo    record, score, train (AWR variants vs BC), eval and plot on the embedded default"
	@echo "make test    run the test suite (creates the venv on first use)"
	@echo "make bench   run the benchmarks, writing bench/results/*.json"
	@echo "make lint    ruff check + format check"
	@echo "venv: $(VENV)"

# Debian packages for headless MuJoCo rendering (EGL on Mesa's software renderer).
sysdeps:
	@if ! ldconfig -p | grep -q 'libEGL_mesa.so.0'; then \
		echo "installing Mesa EGL (headless MuJoCo rendering)"; \
		if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq \
			libegl1 libegl-mesa0 libgl1-mesa-dri libgles2; \
	fi

# No prerequisite: the venv's path already carries the lock's hash (a fresh clone's newer file
# times must not trigger a rebuild).
$(VENV)/.deps-installed:
	@test -n "$(PYTHON312)" || { echo "error: Python 3.12 not found (LeRobot 0.6 needs it): install python3.12 or pass PYTHON312=/path/to/python3.12" >&2; exit 1; }
	@echo "creating $(VENV) with $(PYTHON312)"
	@rm -rf "$(VENV)" && mkdir -p "$(dir $(VENV))"
	"$(PYTHON312)" -m venv "$(VENV)"
	"$(PY)" -m pip install --quiet --upgrade pip $(PIP_QUIET)
	"$(PY)" -m pip install --quiet -r requirements.lock $(PIP_QUIET)
	@touch "$@"

# The project itself is installed editable into the shared venv, with its LeRobot plugin
# distributions (plugins/lerobot_*: LeRobot's scripts import installed `lerobot_env_*` /
# `lerobot_policy_*` distributions, so lerobot-train / lerobot-eval know `--env.type=sim_xarm7` and
# `--policy.type=srpo_tokens|srpo_flow` with no flag); re-point them whenever this clone or a
# pyproject.toml differs from what is installed (cheap: no dependency resolution).
PLUGIN_PYPROJECTS := $(sort $(wildcard plugins/lerobot_*/pyproject.toml))
venv: sysdeps $(VENV)/.deps-installed
	@stamp="$(CURDIR) $$(cat pyproject.toml $(PLUGIN_PYPROJECTS) | sha256sum | cut -c1-12)"; \
	if [ "$$(cat "$(VENV)/.project-installed" 2>/dev/null)" != "$$stamp" ]; then \
		{ "$(PY)" -m pip install --quiet --no-deps --no-build-isolation -e . \
			$(addprefix -e ,$(dir $(PLUGIN_PYPROJECTS))) \
			&& "$(PY)" -m srpo_lerobot.utils.lerobot_plugins; } > "$(VENV)/.project-install.log" 2>&1 \
			|| { cat "$(VENV)/.project-install.log"; exit 1; }; \
		echo "$$stamp" > "$(VENV)/.project-installed"; \
	fi
	@ln -sfn "$(VENV)" .venv

DEMO_ARGS := $(if $(FORCE),--force=true,)
demo: venv
	HF_HUB_OFFLINE=1 WANDB_MODE=disabled "$(VENV)/bin/srpo-demo" --output_dir=outputs/demo --seed=0 $(DEMO_ARGS)

test: venv
	$(TEST_ENV) "$(PY)" -m pytest $(PYTEST_ARGS)

# The benchmarks (slow: tens of minutes on 2 cores); each writes bench/results/*.json.
BENCH_ENV := HF_HUB_OFFLINE=1 WANDB_MODE=disabled
HELDOUT := datasets/progress_heldout
bench: venv
	$(BENCH_ENV) "$(PY)" bench/bench_sim.py --seed=0
	test -f $(HELDOUT)/meta/info.json || $(BENCH_ENV) "$(VENV)/bin/srpo-record" \
		--config_path=datasets/progress_heldout.yaml --dataset.root=$(HELDOUT)
	$(BENCH_ENV) "$(VENV)/bin/srpo-bench" progress --dataset.root=$(HELDOUT) --seed=0
	$(BENCH_ENV) "$(VENV)/bin/srpo-bench" policy --seed=0
	$(BENCH_ENV) "$(VENV)/bin/srpo-bench" online --seed=0

lint: venv
	"$(VENV)/bin/ruff" check .
	"$(VENV)/bin/ruff" format --check .

format: venv
	"$(VENV)/bin/ruff" format .
	"$(VENV)/bin/ruff" check --fix .

lock: venv
	@{ echo "# Exact versions installed and tested together (Python 3.12, linux x86_64)."; \
	   echo "# Regenerate from a working venv with: make lock"; \
	   "$(PY)" -m pip freeze --exclude-editable | grep -v '^srpo-lerobot'; } > requirements.lock.tmp
	@mv requirements.lock.tmp requirements.lock && echo "wrote requirements.lock"

clean-venv:
	rm -rf "$(VENV)"
