# Two entry points: `make demo` (set up, then run the main job) and `make test` (set up, then test).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_STAMP := $(VENV)/.pip-installed
# The participant page's client: viser's client source + our patch, built with npm/vite (README).
CLIENT_INPUTS := app/web/client/make_client.py app/web/client/install_mediapipe.py \
	$(wildcard app/web/client/*.patch) \
	$(shell find app/web/client/src -type f 2>/dev/null)

.PHONY: demo test test-heavy lint bench setup clean

$(PIP_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,ray]'
	touch $(PIP_STAMP)

# make_client.py keeps its own stamp (viser version + hash of patch and sources): it rebuilds only when
# they change, and fails loudly when the patch does not apply to the installed viser.
$(STAMP): $(PIP_STAMP) $(CLIENT_INPUTS)
	$(BIN)/python app/web/client/make_client.py
	$(BIN)/python app/web/client/install_mediapipe.py
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/handover demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest -q

# the heavy browser runs (the scripted first-time participant, review, webcam; marker `heavy`): not in
# `make test`, because at ~3 frames/s of software WebGL they take minutes and are sensitive to other load
test-heavy: $(STAMP)
	$(BIN)/pytest -q -m heavy

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) build app/web/client/build *.egg-info .pytest_cache .mypy_cache .ruff_cache
