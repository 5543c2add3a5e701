# The two commands of the README:
#   make demo   - solve the built-in synthetic puzzle and save a 3D napari screenshot
#   make test   - the whole test suite: lint and types, the tests (GL tests under a
#                 virtual display), the docstring examples and the docs build
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_OUT ?= out/puzzle.png

.PHONY: demo test bootstrap lint pytest docs

bootstrap:
	@scripts/bootstrap.sh

demo: bootstrap
	@scripts/with-display.sh $(PY) -m napari_volume_puzzle demo --output $(DEMO_OUT)

test: bootstrap lint pytest docs

lint: bootstrap
	@echo "lint: ruff check, ruff format --check, mypy"
	@$(VENV)/bin/ruff check src tests benchmarks docs conftest.py
	@$(VENV)/bin/ruff format --check src tests benchmarks docs conftest.py
	@$(VENV)/bin/mypy

pytest: bootstrap
	@scripts/with-display.sh $(PY) -m pytest $(PYTEST_ARGS)

docs: bootstrap
	@echo "docs: API reference (mkdocs --strict)"
	@$(VENV)/bin/mkdocs build --strict --quiet --site-dir build/site
