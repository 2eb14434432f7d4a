# Two entry points for a fresh machine: `make run` (server with the shipped model on SQLite)
# and `make test` (ruff + every test, what CI runs). Both create .venv when absent.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: run test test-fast test-postgres lint lint-js bench clean

$(PY):
	python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip

$(VENV)/.runtime: pyproject.toml | $(PY)
	$(PIP) install -q -e .
	touch $@

$(VENV)/.dev: pyproject.toml | $(PY)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[train,dev]'
	touch $@ $(VENV)/.runtime

run: $(VENV)/.runtime
	$(VENV)/bin/groundrisk serve --host $(HOST) --port $(PORT)

lint: $(VENV)/.dev lint-js
	$(VENV)/bin/ruff check app tests bench

# eslint over the browser's ES modules and their node tests (eslint.config.js), the pinned eslint of
# package-lock.json installed by npm ci into node_modules; without npm it is skipped with a note, except in CI
# (.ci/run installs node and npm)
lint-js:
	@if command -v npm >/dev/null; then \
	  [ node_modules/.package-lock.json -nt package-lock.json ] || npm ci --no-audit --no-fund --silent; \
	  npx --no-install eslint static/js tests/web/js; \
	elif [ -n "$$CI" ]; then echo "lint-js: npm is required in CI (.ci/run installs it)"; exit 1; \
	else echo "lint-js: npm not installed: eslint skipped"; fi

test: lint
	$(PY) -m pytest -q

# ruff + the core and API tests: all but the costly markers, torch (training) among them (docs/testing.md)
test-fast: lint
	$(PY) -m pytest -q -m "not (browser or fuzz or celery or postgres or video or pdf or torch)"

# the database-backed web tests again, on a throwaway PostgreSQL server (needs Debian's postgresql package)
test-postgres: $(VENV)/.dev
	GROUNDRISK_TEST_DATABASE=postgresql $(PY) -m pytest -q tests/web -m "not browser"

bench: $(VENV)/.dev
	$(PY) bench/inference.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache node_modules
