# The two commands README promises: `make run` and `make test`. Both set everything up first.
PY := .venv/bin/python
ARGS ?=

.PHONY: setup run test bench demo

setup:
	@bash scripts/setup.sh

run: setup
	$(PY) app.py $(ARGS)

test: setup
	$(PY) -m pytest $(ARGS)

demo: setup
	$(PY) -m backend.data.synthetic --demo --out datasets/demo
