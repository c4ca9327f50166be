# mimika: the two README commands are `make demo` and `make test`; both set everything up.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.mimika-installed
GL_PKGS = libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri
DEMO_OUT ?= demo-out

.PHONY: setup gl demo test test-dcc dcc-venv bench clean

setup: gl $(STAMP)

# The Python environment: a venv with the package (editable) and its test extras.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
	  { echo "mimika needs Python >= 3.11 as $(PYTHON); got $$($(PYTHON) --version)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

# Headless OpenGL (Mesa llvmpipe through EGL): the Debian packages of docs/ENVIRONMENT.md, and
# python3-venv where Debian's Python lacks ensurepip (venv creation needs it).
gl:
	@missing=""; for p in $(GL_PKGS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "ok installed" || missing="$$missing $$p"; \
	done; \
	$(PYTHON) -c 'import ensurepip' 2>/dev/null || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing missing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	  else \
	    echo "missing Debian packages (headless GL, venv); run as root:"; \
	    echo "  apt-get update && apt-get install -y --no-install-recommends$$missing"; \
	    exit 1; \
	  fi; \
	fi

test: setup
	$(PY) -m pytest -q

# The Blender tier (docs/usd.md): bpy pins numpy<2, so it gets its own venv and runs as a
# subprocess of the tests in tests/dcc (skipped by `make test`). About 1 GB, a 374 MB download.
DCC_VENV  ?= .venv-dcc
DCC_STAMP  = $(DCC_VENV)/.mimika-dcc-installed
$(DCC_STAMP):
	$(PYTHON) -m venv $(DCC_VENV)
	$(DCC_VENV)/bin/pip install -q bpy==5.0.1 "numpy<2" pytest
	@touch $(DCC_STAMP)

dcc-venv: $(DCC_STAMP)

test-dcc: setup $(DCC_STAMP)
	MIMIKA_DCC_PYTHON=$(abspath $(DCC_VENV))/bin/python $(PY) -m pytest -q tests/dcc

# The demo job (samples/demo.toml): Jaw retargeted onto the scanned head, rendered, USD, report.
demo: setup
	$(VENV)/bin/mimika run samples/demo.toml --output $(DEMO_OUT)
	@echo "demo outputs are in $(DEMO_OUT)/: open $(DEMO_OUT)/report.html (or report.md)"

# The pyrender peer of benchmarks/render.py lives in its own venv (it pins numpy<2 and PyOpenGL);
# without it the render table says "skipped" and why.
PYR_VENV ?= .venv-pyrender
$(PYR_VENV)/.mimika-installed:
	$(PYTHON) -m venv $(PYR_VENV)
	$(PYR_VENV)/bin/pip install -q pyrender==0.1.45 "numpy<2" PyOpenGL==3.1.0
	@touch $@

bench: setup
	-@$(MAKE) --no-print-directory $(PYR_VENV)/.mimika-installed || echo "pyrender peer unavailable: its venv could not be made"
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(DCC_VENV) $(PYR_VENV) $(DEMO_OUT) .pytest_cache .hypothesis
