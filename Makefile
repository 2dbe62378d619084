# Entry points that work on a fresh machine: `make train`, `make test` and `make notebook`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: train test notebook bench clean-venv

# One marker per install, each newer than pyproject.toml once that install is done: `make train` needs the
# runtime only, `make test` the [dev] extra (pytest, warp-lang: ~1.8 GB), `make notebook` [notebook]. An
# extra's install includes the runtime, so it renews the runtime's marker too; switching back and forth
# reinstalls nothing.
$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(BIN)/.installed-runtime: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(BIN)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $@ $(BIN)/.installed-runtime

$(BIN)/.installed-notebook: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[notebook]"
	touch $@ $(BIN)/.installed-runtime

# The main job: a small PPO training on the CPU that learns its task in about 6 minutes: bi_lift from starts
# up to 5 mm off or into the object (the task's default is the original's 5 mm squeeze, which holding still
# already lifts), so that the policy must close the grip before it lifts; holding still gets 7 of 20 of these
# (docs/results.md, "The CPU defaults"). ARGS="--task bi_push" replaces these flags.
train: ARGS ?= --task bi_lift --set start_indentation_range_m=-0.005,0.005 --num-timesteps 262144
train: $(BIN)/.installed-runtime
	MUJOCO_GL=egl $(BIN)/python -m bitouch_mjx.train $(ARGS)

test: $(BIN)/.installed-dev
	MUJOCO_GL=egl $(BIN)/python -m pytest -q $(ARGS)

# JupyterLab on notebooks/: it prints the URL to open (ARGS="--no-browser --port 8889" on a remote machine).
# Jupyter refuses to run as root unless told, and root is who runs on a fresh container.
notebook: $(BIN)/.installed-notebook
	MUJOCO_GL=egl $(BIN)/jupyter lab --notebook-dir=notebooks $(if $(filter 0,$(shell id -u)),--allow-root) $(ARGS)

bench: $(BIN)/.installed-runtime
	$(BIN)/python -m bitouch_mjx.bench $(ARGS)

clean-venv:
	rm -rf $(VENV)
