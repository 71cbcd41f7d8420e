# The two entry points of README.md; both set the machine up first.
PRESET ?= neusser2022
OUT ?= out/$(PRESET)

.PHONY: setup design test bench

setup:
	bash scripts/setup.sh

design: setup
	invctl design --preset $(PRESET) --out $(OUT)

test: setup
	python3 -m pytest -q

bench: setup
	python3 benchmarks/bench_design.py
