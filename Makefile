# The two commands README promises: `make run` and `make test`. Both set everything up first.
PY := .venv/bin/python
ARGS ?=
# test worker processes (pytest-xdist): one per core, at most 4 (each holds its own torch and model copies)
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)

.PHONY: setup run test bench demo

setup:
	@bash scripts/setup.sh

run: setup
	$(PY) app.py $(ARGS)

test: setup
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile $(ARGS)

demo: setup
	$(PY) -m backend.data.synthetic --demo --out datasets/demo
