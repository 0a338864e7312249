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
	$(BIN)/python -m pip install --quiet -e '.[test,arms]'
	touch $(STAMP)

# Case I with and without the observer: figures, replay.html and a summary in out/case1/.
demo: $(STAMP)
	$(BIN)/drake-prioctl compare case1 --out out/case1

# Tests marked slow (long simulations, the wheel install) run only when CI is set, as in .ci/run.
test: $(STAMP)
	$(BIN)/ruff check drake_prioctl tests examples
	$(BIN)/python -m pytest -q $(if $(CI),,-m "not slow")

bench: $(STAMP)
	$(BIN)/drake-prioctl bench

diagrams: $(STAMP)
	$(BIN)/drake-prioctl diagram --all

clean:
	rm -rf $(VENV) out
