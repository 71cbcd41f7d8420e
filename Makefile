# The two entry points of README.md; both set the machine up first.
PRESET ?= neusser2022
OUT ?= out/$(PRESET)

.PHONY: setup design test bench fuzz

FUZZ_SECONDS ?= 3600
FUZZ_JOBS ?= 1

setup:
	bash scripts/setup.sh

design: setup
	invctl design --preset $(PRESET) --out $(OUT)

test: setup
	python3 -m pytest -q

bench: setup
	python3 benchmarks/bench_design.py

# Long libFuzzer run of the node (firmware_c/ivc_node_fuzz.c) linked with the generated q31
# controller of $(OUT) (designed and generated first when missing); findings in build/fuzz/artifacts.
fuzz: setup
	test -f $(OUT)/design.json || python3 -m codegen.cli design --preset $(PRESET) --out $(OUT)
	test -f $(OUT)/c/ivc_ctrl.h || python3 -m codegen.cli generate $(OUT) --quiet
	python3 -m hil.fuzz $(OUT) --seconds $(FUZZ_SECONDS) --jobs $(FUZZ_JOBS) --out build/fuzz
