# redpar: two-command quick start.  `make demo` and `make test` both create .venv on first use.
PYTHON ?= python3
# e.g. VENV_FLAGS=--system-site-packages on the lab PC, so the venv sees Debian's python3-comedilib
VENV_FLAGS ?=
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.redpar-installed
OUT    ?= out

.PHONY: demo test bench lint notebooks clean

# Re-install only when pyproject.toml, setup.py or the compiled tick's source changes (the stamp is newer than
# them otherwise): the install builds the C extension redpar.deploy._tick in place.
$(STAMP): pyproject.toml setup.py redpar/deploy/_tick.c
	$(PYTHON) -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/redpar demo --out $(OUT)

# The suite in two passes: everything but the wall-clock tests on TEST_WORKERS processes (pytest-xdist, one
# test file per worker at a time, so a module's compiled fixtures are built once), then the `timing` tests
# (real-time loops, busy neighbours) alone, so that no other test steals their CPU.  TEST_WORKERS=0 runs the
# first pass in this process.  Both passes share the compilation cache (tests/conftest.py).
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m 'not timing'
	$(PY) -m pytest -q -m timing

bench: $(STAMP)
	$(PY) -m benchmarks

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis

# Mutation check of redpar/deploy/ (docs/mutation.md): mutmut 3 ([tool.mutmut] in pyproject.toml) with the
# deploy tests only; slow (hours on one worker), so not in CI and not part of `make test`.
# MUTANTS='redpar.deploy.safety.*' restricts the run to the matching mutant names; JOBS=N runs N workers;
# SAMPLE=200 (SEED=12) runs a uniform random sample of that many mutants instead (a first `mutmut run` that
# matches no mutant generates them and collects the per-test coverage).  Summary and survivors at the end.
MUTMUT_VERSION ?= 3.10.0
MUTANTS ?=
JOBS ?= 1
SAMPLE ?=
SEED ?= 12
MUTMUT_ENV = JAX_COMPILATION_CACHE_DIR=$(CURDIR)/out/jax-cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0 \
  JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES=0 MPLBACKEND=Agg HYPOTHESIS_PROFILE=ci
.PHONY: mutate-deploy
mutate-deploy: $(STAMP)
	$(PY) -m pip install --quiet mutmut==$(MUTMUT_VERSION)
ifneq ($(SAMPLE),)
	$(MUTMUT_ENV) $(VENV)/bin/mutmut run 'redpar.deploy.no-such-mutant' > /dev/null || true
	$(VENV)/bin/mutmut results --all true | $(PY) scripts/mutation_sample.py sample $(SAMPLE) $(SEED) \
	  > out/mutants/sample.txt
	$(MUTMUT_ENV) $(VENV)/bin/mutmut run --max-children $(JOBS) $$(cat out/mutants/sample.txt) || true
	$(VENV)/bin/mutmut results --all true | $(PY) scripts/mutation_sample.py summary out/mutants/sample.txt
else
	$(MUTMUT_ENV) $(VENV)/bin/mutmut run --max-children $(JOBS) $(MUTANTS) || true
	$(VENV)/bin/mutmut results --all true | $(PY) scripts/mutation_sample.py summary
endif

# Mutation check of the other packages (docs/mutation.md): PKG=model|control|distribution|sim|verify|tuning|
# identify, each with its own tests ([tool.redpar.mutate.PKG] in pyproject.toml), or PKG=all for one uniform
# sample over all of them; in out/mutate/PKG/.  MUTANTS, JOBS, SAMPLE and SEED as for mutate-deploy.
PKG ?=
MUTATE_DIR = out/mutate/$(PKG)
MUTMUT_IN = cd $(MUTATE_DIR) && $(MUTMUT_ENV) $(CURDIR)/$(VENV)/bin/mutmut
SUMMARY = $(CURDIR)/$(PY) $(CURDIR)/scripts/mutation_sample.py
.PHONY: mutate
mutate: $(STAMP)
	@test -n "$(PKG)" || { echo "usage: make mutate PKG=model|control|distribution|sim|verify|tuning|identify|all" \
	  "[SAMPLE=N SEED=S | MUTANTS=pattern] [JOBS=N]"; exit 2; }
	$(PY) -m pip install --quiet mutmut==$(MUTMUT_VERSION)
	$(PY) scripts/mutation_sample.py setup $(PKG) $(MUTATE_DIR)
ifneq ($(SAMPLE),)
	$(MUTMUT_IN) run 'redpar.no-such-mutant' > /dev/null || true
	$(MUTMUT_IN) results --all true | $(SUMMARY) sample $(SAMPLE) $(SEED) > $(CURDIR)/$(MUTATE_DIR)/sample.txt
	$(MUTMUT_IN) run --max-children $(JOBS) $$(cat $(CURDIR)/$(MUTATE_DIR)/sample.txt) || true
	$(MUTMUT_IN) results --all true | $(SUMMARY) summary $(CURDIR)/$(MUTATE_DIR)/sample.txt
else
	$(MUTMUT_IN) run --max-children $(JOBS) $(MUTANTS) || true
	$(MUTMUT_IN) results --all true | $(SUMMARY) summary
endif
