# Two entry points that work on a fresh machine: `make train` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: train test bench clean-venv

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $@

# Small but real PPO training on the CPU (the main job); pass flags with ARGS="--task bi_push".
train: $(BIN)/.installed
	MUJOCO_GL=egl $(BIN)/python -m bitouch_mjx.train $(ARGS)

test: $(BIN)/.installed
	MUJOCO_GL=egl $(BIN)/python -m pytest -q $(ARGS)

bench: $(BIN)/.installed
	$(BIN)/python -m bitouch_mjx.bench $(ARGS)

clean-venv:
	rm -rf $(VENV)
