# Two entry points: `make demo` (the cart-pole ICL demo on the CPU) and `make test`.
# Both create the environment in .venv if it is missing; torch and all dependencies are pinned
# in constraints.txt (torch 2.13.0 CPU build); the fla extra (fla-core, pure Python) lets the
# tests check our layout against fla's reference GSA on the CPU. --no-compile: Python compiles
# what it imports on first use instead of pip compiling every file (ray, torch): ~50 s less.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast install clean-venv

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --no-compile -c constraints.txt -e '.[test,fla,miniworld]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/l2world demo $(DEMO_ARGS)

# pytest-xdist: TEST_JOBS test processes (one per core here; each torch at one thread,
# tests/conftest.py), tests handed out as workers free up; TEST_JOBS=0 runs them in this process.
TEST_JOBS ?= 2
XDIST = $(if $(filter 0,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist worksteal)

test: $(STAMP)
	$(PY) -m pytest -q $(XDIST) $(TEST_ARGS)

# The inner loop: everything but the tests marked slow (long end-to-end runs); CI runs `test`.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(XDIST) $(TEST_ARGS)

clean-venv:
	rm -rf $(VENV)
