VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test lint clean

setup:
	@bash deploy/setup.sh

demo: setup
	@$(VENV)/bin/doorway run --family house --seed 1 --out runs/demo

test: setup
	@$(PY) -m pytest -q

lint: setup
	@$(VENV)/bin/ruff check .
	@$(VENV)/bin/lint-imports --no-logo --no-cache

clean:
	rm -rf $(VENV) runs .pytest_cache
