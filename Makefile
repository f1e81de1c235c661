# Everything the project needs is installed here; a fresh clone needs only python3.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
EXTRAS ?= test,ray,umap,docs,fast
DATA ?=
OUT ?= outputs
AV2_READERS := av2==0.3.6

.PHONY: install test lint pytest demo docs clean

install: $(STAMP)

$(STAMP): pyproject.toml Makefile constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The CPU build of torch; an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q -c constraints.txt torch==2.13.0
	# constraints.txt pins the libraries the frozen artifacts were built with.
	$(PY) -m pip install -q -c constraints.txt -e '.[$(EXTRAS)]'
ifneq (,$(findstring test,$(EXTRAS)))
	# Test only: Argoverse 2's own submission readers, to read the av2 exports back. --no-deps, so
	# that av2 pulls neither another torch nor its sensor-data stack; its submission reader needs
	# only numpy, pandas, pyarrow and universal-pathlib (in the test extra). av2 0.2.x goes to its
	# own folder.
	$(PY) -m pip install -q --no-deps $(AV2_READERS)
	$(PY) -m pip install -q --no-deps --upgrade --target $(VENV)/av2-0.2 av2==0.2.1
endif
	@touch $(STAMP)

lint: install
	$(VENV)/bin/ruff check longcomp_bench tests benchmarks
	$(VENV)/bin/ruff format --check longcomp_bench tests benchmarks
	$(VENV)/bin/mypy longcomp_bench

pytest: install
	@$(VENV)/bin/pytest -q -p no:cacheprovider; rc=$$?; echo "pytest exited $$rc"; exit $$rc

test: lint pytest

demo: install
	$(VENV)/bin/longcomp demo --out $(OUT) $(if $(DATA),--db $(DATA),)

docs: install
	$(PY) -m pdoc longcomp_bench longcomp_bench.core longcomp_bench.io longcomp_bench.synth longcomp_bench.features longcomp_bench.contexts longcomp_bench.splits longcomp_bench.evaluation longcomp_bench.baselines longcomp_bench.leaderboard longcomp_bench.viz longcomp_bench.parallel longcomp_bench.frozen -o build/docs

clean:
	rm -rf build dist *.egg-info
