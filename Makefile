# Everything the project needs is installed here; a fresh clone needs only python3.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
EXTRAS ?= test,ray,umap,docs,fast
DATA ?=
OUT ?= outputs

.PHONY: install test lint pytest demo docs clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The CPU build of torch; an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[$(EXTRAS)]'
	@touch $(STAMP)

lint: install
	$(VENV)/bin/ruff check longcomp_bench tests benchmarks

pytest: install
	@$(VENV)/bin/pytest -q -p no:cacheprovider; rc=$$?; echo "pytest exited $$rc"; exit $$rc

test: lint pytest

demo: install
	$(VENV)/bin/longcomp demo --out $(OUT) $(if $(DATA),--db $(DATA),)

docs: install
	$(PY) -m pdoc longcomp_bench longcomp_bench.io longcomp_bench.synth longcomp_bench.features longcomp_bench.contexts longcomp_bench.splits longcomp_bench.evaluation longcomp_bench.baselines longcomp_bench.leaderboard longcomp_bench.viz longcomp_bench.parallel longcomp_bench.frozen -o build/docs

clean:
	rm -rf build dist *.egg-info
