# The two commands of the README:
#   make demo   - solve the built-in synthetic puzzle and save a 3D napari screenshot
#   make test   - run the whole test suite (GL tests under a virtual display)
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_OUT ?= out/puzzle.png

.PHONY: demo test bootstrap

bootstrap:
	@scripts/bootstrap.sh

demo: bootstrap
	@scripts/with-display.sh $(PY) -m napari_volume_puzzle.cli demo --output $(DEMO_OUT)

test: bootstrap
	@scripts/with-display.sh $(PY) -m pytest $(PYTEST_ARGS)
