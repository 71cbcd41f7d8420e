# The two entry points of README.md; both set the machine up first (scripts/setup.sh), into a
# project venv (.venv): Debian's system Python refuses `pip install` outside one (PEP 668).
PRESET ?= neusser2022
OUT ?= out/$(PRESET)
PYTHON ?= python3
VENV ?= .venv
VPY := $(VENV)/bin/python
export PYTHON VENV

.PHONY: setup setup-design design test bench fuzz

# pytest-xdist workers of `make test` (auto: one per core); each test module runs on one worker
TEST_WORKERS ?= auto
FUZZ_SECONDS ?= 3600
FUZZ_JOBS ?= 1

# what `make design` needs: Python (venv, headers) and a C compiler
setup-design:
	bash scripts/setup.sh design

# what `make test` needs besides: cross compiler, valgrind, clang/libFuzzer, User-Mode Linux, CAN tools
setup:
	bash scripts/setup.sh test

design: setup-design
	$(VENV)/bin/invctl design --preset $(PRESET) --out $(OUT)

test: setup
	$(VPY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

bench: setup-design
	$(VPY) benchmarks/bench_design.py

# Long libFuzzer run of the node (firmware_c/node/ivc_node_fuzz.c) linked with the generated q31
# controller of $(FUZZ_OUT) (designed and generated first when missing); findings in build/fuzz/artifacts.
# The design is the preset with control.structure = "exact" (the exact law's 16-state frame: the
# larger input space); hil.fuzz takes robust designs too (tests/test_hil_fuzz.py runs both).
FUZZ_OUT ?= out/$(PRESET)-exact
fuzz: setup
	mkdir -p build
	printf '[control]\nstructure = "exact"\n' > build/exact.toml
	test -f $(FUZZ_OUT)/design.json || $(VPY) -m codegen.cli design --config build/exact.toml --out $(FUZZ_OUT)
	test -f $(FUZZ_OUT)/c/ivc_ctrl.h || $(VPY) -m codegen.cli generate $(FUZZ_OUT) --quiet
	$(VPY) -m hil.fuzz $(FUZZ_OUT) --seconds $(FUZZ_SECONDS) --jobs $(FUZZ_JOBS) --out build/fuzz
