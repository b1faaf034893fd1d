# One entry point for a fresh machine: `make demo` and `make test` are the README's two commands.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: venv demo test test-heavy bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,learn,ray,bench]'
	touch $@

venv: $(BIN)/.installed

demo: venv
	$(BIN)/swarm run scenarios/demo.toml

# Two pytest workers (pytest-xdist): most tests wait on robot processes, not on a core.
test: venv
	$(BIN)/python -m pytest -q -n 2

# The long checks the default run leaves out; pytest's exit 5 (nothing collected) is a failure.
test-heavy: venv
	$(BIN)/python -m pytest -q -m heavy; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-heavy: pytest collected no heavy tests; failing" >&2; exit 1; fi; \
	exit $$rc

clean:
	rm -rf $(VENV) build *.egg-info
