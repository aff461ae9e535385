# `make demo` and `make test` create .venv on first use (and again whenever pyproject.toml changes).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test lint sample model clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/boxintent process recordings/sample/scene.mp4 --out out/demo --force

test: $(VENV)/.installed
	$(BIN)/python -m pytest -q

lint: $(VENV)/.installed
	$(BIN)/ruff check .

# Regenerate the committed sample recording.
sample: $(VENV)/.installed
	$(BIN)/boxintent synth recordings/sample --seed 4 --goals 3 --boxes-per-color 2 --size 640x480 --fps 10 --force

# Rebuild the shipped intent model from synthetic position-level trials.
model: $(VENV)/.installed
	$(BIN)/boxintent train --out models/default_model.npz --force

clean:
	rm -rf $(VENV) out
