# `make test` and `make demo` are the two commands of the README's Quick start; both build .venv from
# nothing but Python 3.11 and pip, at the versions of requirements.lock (`make lock` writes it anew
# from pyproject.toml).
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
LOCK := requirements.lock
PIP_INSTALL := $(PY) -m pip install -q -c $(LOCK)
# An editable install leaves our modules uncompiled, and where PYTHONDONTWRITEBYTECODE is set (as
# on the CI machines) every command would compile them again at each start (40 ms of
# `mission-sim`'s): byte-compiled once here, as a wheel's install does.
COMPILE := $(PY) -m compileall -q protocol mission_planner sim

.PHONY: test check static demo lint format bench lock clean

$(PY):
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(VENV)/.runtime: pyproject.toml $(LOCK) | $(PY)
	$(PIP_INSTALL) -e .
	$(COMPILE)
	touch $@

$(VENV)/.test: pyproject.toml $(LOCK) | $(PY)
	$(PIP_INSTALL) -e ".[test]"
	$(COMPILE)
	touch $(VENV)/.runtime $@

$(VENV)/.bench: pyproject.toml $(LOCK) | $(PY)
	$(PIP_INSTALL) -e ".[test,bench]"
	$(COMPILE)
	touch $(VENV)/.runtime $(VENV)/.test $@

# ruff, the type checker and the import contracts, then the whole suite.
test: static
	$(PY) -m pytest

# The same checks and the fast tests only (no sockets, zenoh or processes: tests/conftest.py).
check: static
	$(PY) -m pytest --no-io -q

static: $(VENV)/.test
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy
	$(VENV)/bin/lint-imports

demo: $(VENV)/.runtime
	$(VENV)/bin/mission-planner demo --plot demo.png

lint: $(VENV)/.test
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

bench: $(VENV)/.bench
	for b in bench/*.py; do $(PY) $$b || exit 1; done

# Every dependency of pyproject.toml (runtime, test and bench extras) pinned, from PyPI alone.
lock:
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q pip-tools
	CUSTOM_COMPILE_COMMAND="make lock" .venv-lock/bin/pip-compile -q --extra test --extra bench --strip-extras \
		--no-emit-index-url --no-emit-trusted-host --no-emit-find-links -o $(LOCK) pyproject.toml

clean:
	rm -rf $(VENV) .venv-lock .pytest_cache .ruff_cache .mypy_cache .import_linter_cache build *.egg-info
	find protocol mission_planner sim -name __pycache__ -type d -prune -exec rm -rf {} +
