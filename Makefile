# `make demo` and `make test` set up everything they need on a fresh machine (scripts/setup.sh).
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup demo test bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml requirements.lock requirements-dev.lock requirements-nodeps.lock scripts/setup.sh
	bash scripts/setup.sh

# The smoke job from scratch: generate (local Ray), merge into a dataset, print its label statistics.
demo: setup
	rm -rf out/smoke out/smoke-dataset
	$(BIN)/factory run jobs/smoke.yaml --out out/smoke
	$(BIN)/factory merge out/smoke --dataset out/smoke-dataset
	$(BIN)/factory stats out/smoke-dataset

test: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/pytest -q

bench: setup
	@for b in bench/bench_*.py; do echo "# $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
