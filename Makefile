# One command each on a fresh machine: `make demo`, `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench prebuilt clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test,bench,mujoco,fast,campaign,plan,report,sil]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/payloadstl demo
	@echo "payloadstl is installed in $(VENV): run '. $(VENV)/bin/activate' to use it (or call $(BIN)/payloadstl)"

test: $(STAMP)
	$(BIN)/ruff check src tests bench docs
	$(BIN)/mypy
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check src tests bench docs
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/payloadstl bench

# the shipped compiled kernels (src/payloadstl/_prebuilt): rebuild after editing a kernel
prebuilt: $(STAMP)
	$(BIN)/python -c 'import sys; from payloadstl.prebuilt import main; sys.exit(main())'

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .pytest_cache
