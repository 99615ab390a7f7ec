# Two entry points for a fresh machine: `make demo` and `make test` (and `make docs`, the site).
# Each creates .venv on first use and installs what it needs into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --quiet --disable-pip-version-check

.PHONY: demo test docs lint bench clean clean-kernels

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	# torch first, pinned: 2.13.0 is a CPU build available locally; anything else pulls CUDA.
	$(PIP) install torch==2.13.0
	$(PIP) install -e ".[rl,dev,ray,docs,examples]"
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/risknav demo

test: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	# Compile the numba kernels once (cached on disk) before the tests start worker processes,
	# which would otherwise each compile them anew on a fresh checkout.
	$(PY) tools/warm_kernels.py
	# Two test processes (pytest-xdist): the suite is independent test by test, and a 2-core
	# machine runs it in two thirds of the time.
	$(PY) -m pytest -q -n 2

# The docs site into site/ (mkdocs.yml); --strict: a broken link, anchor or API reference fails.
docs: $(VENV)/.installed
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_filter.py

clean:
	rm -rf $(VENV) build site *.egg-info

# numba's on-disk cache of the kernels: a cached kernel is not recompiled when a kernel it calls
# (in another file) changes. `import safety_filter` clears it when a source changed
# (safety_filter/kernel_cache.py); this target does it by hand (docs/cli.md#warm-up).
clean-kernels:
	find safety_filter risk_nav_env agents -name '*.nbi' -delete -o -name '*.nbc' -delete
