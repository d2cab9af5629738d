# hybridctl: `make demo` and `make test` are the quick start; each installs what it needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: demo test lint typecheck unit test-fr3 hil-quick fuzz bench hil chaos clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@rm -f $(VENV)/.installed-*
	@touch $@

WASM   := node_modules/@micropython/micropython-webassembly-pyscript/micropython.mjs

$(WASM): package.json
	npm install --no-package-lock --no-audit --no-fund --silent
	@touch $@

# the platform's stacking on the physics rig, judged by where the cups end (5 runs, ~5 min);
# `hybridctl demo` alone is the kinematic rig's quick one (real MicroPython behind a pty)
demo: $(STAMP)
	$(VENV)/bin/hybridctl demo --physics --task stack --out demo-out

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

# two workers, each test file on one of them (its taught fixtures taught once): much of the
# suite waits on real-time loops, so two share two cores well; PYTEST_WORKERS=0 runs it in
# one process (as `pytest` alone does)
PYTEST_WORKERS ?= 2
unit: $(STAMP) $(WASM)
	$(PY) -m pytest -n $(PYTEST_WORKERS) --dist loadfile --ignore=host/tests/test_fr3_sim.py

# the FR3 adapter against franky-sim: a large install of its own (MuJoCo, Pinocchio). If it
# cannot install here, the tests run anyway and are reported as skipped with pip's reason.
FR3STAMP := $(VENV)/.fr3-sim-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)
$(FR3STAMP): $(STAMP)
	@rm -f $(VENV)/.fr3-sim-*
	@if $(PY) -m pip install -q -e '.[fr3-sim]' > $(VENV)/fr3-install.log 2>&1; then touch $@; \
	else echo "franky-sim did not install (see $(VENV)/fr3-install.log); the FR3 tests will skip"; tail -3 $(VENV)/fr3-install.log; fi

test-fr3: $(STAMP)
	@$(MAKE) --no-print-directory $(FR3STAMP) || true
	@if [ -f $(FR3STAMP) ]; then HYBRIDCTL_REQUIRE_FR3_SIM=1 $(PY) -m pytest host/tests/test_fr3_sim.py -rs; \
	else $(PY) -m pytest host/tests/test_fr3_sim.py -rs; fi

fuzz: $(STAMP)
	$(PY) tools/fuzz_protocol.py --seconds 60

# the acceptance suite against the emulator, both runtimes (a short soak; `make hil` soaks 60 s)
hil-quick: $(STAMP)
	$(PY) -m pytest hil_tests -p no:cacheprovider --runtime cpython --soak-s 10 --report hil-report-cpython.json
	$(PY) -m pytest hil_tests -p no:cacheprovider --runtime micropython --soak-s 10 --report hil-report-micropython.json

hil: $(STAMP)
	$(PY) -m pytest hil_tests -p no:cacheprovider --runtime cpython --soak-s 60 --report hil-report-cpython.json
	$(PY) -m pytest hil_tests -p no:cacheprovider --runtime micropython --soak-s 60 --report hil-report-micropython.json

test: lint typecheck unit test-fr3 hil-quick

# the fault harness: teach and run under load, stalls and a noisy link (~25 min; make test runs two cases)
chaos: $(STAMP)
	$(PY) tools/chaos.py --json chaos-report.json

bench: $(STAMP)
	@for b in tools/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) node_modules .pytest_cache .mypy_cache .ruff_cache .hypothesis .fuzz-corpus demo-out
