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

# Long libFuzzer run of the node (firmware_c/node/ivc_node_fuzz.c) linked with the generated q31
# controller of $(FUZZ_OUT) (designed and generated first when missing); findings in build/fuzz/artifacts.
# The design is the preset with control.structure = "exact" (the exact law's 16-state frame: the
# larger input space); hil.fuzz takes robust designs too (tests/test_hil_fuzz.py runs both).
FUZZ_OUT ?= out/$(PRESET)-exact
fuzz: setup
	mkdir -p build
	printf '[control]\nstructure = "exact"\n' > build/exact.toml
	test -f $(FUZZ_OUT)/design.json || python3 -m codegen.cli design --config build/exact.toml --out $(FUZZ_OUT)
	test -f $(FUZZ_OUT)/c/ivc_ctrl.h || python3 -m codegen.cli generate $(FUZZ_OUT) --quiet
	python3 -m hil.fuzz $(FUZZ_OUT) --seconds $(FUZZ_SECONDS) --jobs $(FUZZ_JOBS) --out build/fuzz
