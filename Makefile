VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test lint clean

setup:
	@bash deploy/setup.sh

demo: setup
	@$(PY) -m shared.cli run --demo

test: setup
	@$(PY) -m pytest -q

lint: setup
	@$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache
