# Every target works on a fresh machine with only python3: the venv is created on first use.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: test demo lint clean notebooks api

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2  # two workers: the suite is compile-bound, one core each

demo: $(STAMP)
	$(BIN)/python studies/lv_montecarlo.py --samples 512 --out out/demo

lint: $(STAMP)
	$(BIN)/ruff check jaxsmc benchmarks tests studies notebooks tools

# notebooks/*.ipynb from notebooks/*.py (jupytext), executed at full size so a code host shows the
# results their text discusses (`tools/gen_notebooks.py --smoke` for a quick check); the tests
# execute them at smoke size, and tests/test_docs.py fails when one is out of date.
notebooks: $(STAMP)
	$(BIN)/python tools/gen_notebooks.py

# docs/api.md from the public docstrings; tests/test_docs.py fails when it is out of date.
api: $(STAMP)
	$(BIN)/python tools/gen_api.py

clean:
	rm -rf $(VENV) out .pytest_cache
