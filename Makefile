# redpar: two-command quick start.  `make demo` and `make test` both create .venv on first use.
PYTHON ?= python3
# e.g. VENV_FLAGS=--system-site-packages on the lab PC, so the venv sees Debian's python3-comedilib
VENV_FLAGS ?=
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.redpar-installed
OUT    ?= out

.PHONY: demo test bench lint notebooks clean

# Re-install only when pyproject.toml changes (the stamp is newer than it otherwise).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/redpar demo --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m benchmarks

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis
