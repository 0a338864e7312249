# The two set-up commands of the README: `make demo` and `make test`.
# Each creates .venv when it is missing and installs the project into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench diagrams clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/drake-prioctl run case3 --out out/case3
	$(BIN)/drake-prioctl run case3 --no-observer --out out/case3_no_observer

test: $(STAMP)
	$(BIN)/ruff check drake_prioctl tests
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/drake-prioctl bench

diagrams: $(STAMP)
	$(BIN)/drake-prioctl diagram --all

clean:
	rm -rf $(VENV) out
