# Two commands: `make demo` and `make test`. Both build .venv from nothing on first use
# and reuse it afterwards (the stamp file is only remade when pyproject.toml changes).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.agrihil-installed
TORCH  := torch==2.13.0

.PHONY: demo test bench clean-venv

$(STAMP): pyproject.toml scripts/system-deps.sh scripts/pip-install.sh
	@scripts/system-deps.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@# torch first: pip takes the CPU build from local disk, and the project's range then admits it.
	@scripts/pip-install.sh $(BIN)/python --upgrade pip
	@scripts/pip-install.sh $(BIN)/python $(TORCH)
	@scripts/pip-install.sh $(BIN)/python -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/agrihil demo

# Lockstep tests on two workers, then the wall-clock tests alone (hil_tests/conftest.py says why).
test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile -m "not realtime"
	$(BIN)/python -m pytest -m realtime

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean-venv:
	rm -rf $(VENV)
