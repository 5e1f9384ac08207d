# hierltl: set up, test, demo and bench from a bare Python.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
KERNEL := $(VENV)/.kernel

.PHONY: install test test-slow demo bench lint clean

install: $(STAMP)

# --no-compile, then compileall: the bytecode of every installed package once, on
# every core, without the packages' own test suites (pip compiles each file in
# turn: 53 s on this 2-core machine, against 20 s).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -c 'import pip, sys; sys.exit(int(pip.__version__.split(".")[0]) < 23)' \
	  || $(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q --no-compile -e '.[dev]'
	@if [ "$$(uname -s)-$$(uname -m)" = "Linux-x86_64" ]; then \
	  $(BIN)/python -m pip install -q --no-compile -e '.[spot]' \
	  || echo "note: the 'spot' extra did not install (its wheel needs glibc >= 2.34); hierltl uses its builtin LTL backend"; \
	fi
	$(BIN)/python -m pip install -q --no-compile -e '.[dask]' \
	  || echo "note: the 'dask' extra did not install; hierltl synthesize --scheduler needs it"
	$(BIN)/python -m compileall -q -j 0 -x '/tests?/' "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" > /dev/null
	@touch $(STAMP)

# The compiled reach engine: one numba kernel for all models, compiled once per machine
# (about 30 s) into numba's cache, here rather than in each test worker; and the
# closed-loop kernels of the office unicycle (about 6 s), which most tests simulate; the two
# compile at once, one per core.
$(KERNEL): $(STAMP) hierlt/reach/_kernel.py hierlt/reach/_tapes.py hierlt/dynamics/intervals.py \
           hierlt/dynamics/codegen.py hierlt/dynamics/trig.py hierlt/sim/kernel.py
	$(BIN)/python -c 'from hierlt.reach.kernel import warm; print(f"reach kernel ready in {warm():.0f} s")' & \
	reach=$$!; \
	$(BIN)/python -c 'import hierlt, hierlt.sim.kernel as k; \
	  office = k.problem_kernels(hierlt.load_problem("problems/office.yaml")); \
	  print(f"closed-loop kernels of the office ready in {office.warm():.0f} s")' && wait $$reach
	@touch $(KERNEL)

# The tests start about 50 Python processes (CLI runs, pool workers): with
# PYTHONDONTWRITEBYTECODE set, each would compile hierlt again, and each pytest
# process would rewrite the asserts of every test module again (12 s a worker).
# --dist worksteal: an idle worker takes queued tests from the busy one (3 to 4 s
# shorter than the default on this 2-core machine, in two A/B pairs).
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -p no:cacheprovider

test: install $(KERNEL)
	$(PYTEST) -m "not slow" -n 2 --dist worksteal   # with the doctests: tests/unit/test_doctests.py

test-slow: install $(KERNEL)
	$(PYTEST) -m slow

demo: install $(KERNEL)
	$(BIN)/hierltl simulate problems/office.yaml
	$(BIN)/hierltl plot problems/office.yaml --route 'p3->p2' --runs 3 --image runs/office/p3-p2.png
	$(BIN)/hierltl plot problems/office.yaml --image runs/office/mission.png

bench: install $(KERNEL)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: install
	$(BIN)/ruff check hierlt cli tests bench
	$(BIN)/mypy hierlt cli

clean:
	rm -rf runs build dist .pytest_cache .hypothesis
