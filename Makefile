# isotrack — `make help` lists the targets. `make test` is what CI runs.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
CARGO ?= cargo

.PHONY: help setup build demo test test-rust test-py bench lint fuzz soak clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

$(VENV)/.deps: pyproject.toml scripts/setup-system.sh
	bash scripts/setup-system.sh
	python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "maturin>=1.5,<2"
	$(VENV)/bin/maturin develop --release -q --extras train,dev
	touch $@

setup: $(VENV)/.deps build ## create .venv and install everything (apt packages included)

build: $(VENV)/.deps ## build the Rust extension into the venv (release, incremental)
	$(VENV)/bin/maturin develop --release -q --skip-install

demo: setup ## simulate every built-in scene and write pictures to demo/
	$(VENV)/bin/isotrack demo --out demo

test: setup test-rust test-py ## run all tests (Rust and Python)

test-rust:
	$(CARGO) test --profile test-release -q

# Test files in parallel (`--dist loadfile`: a file's module fixtures run once), one worker a
# core of the 2-core reference machine: 447 tests in 333 s against 452-474 s one at a time.
PYTEST_WORKERS ?= 2
test-py:
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile

bench: setup ## criterion benchmarks and `isotrack bench` (writes bench.json)
	$(CARGO) bench -p isotrack-core --bench core
	$(VENV)/bin/isotrack bench --out bench.json

fuzz: ## long fuzz runs: proptest 100k cases per target, then libFuzzer 60 s per target if cargo-fuzz is there
	PROPTEST_CASES=100000 $(CARGO) test --release -q -p isotrack-core --test proptests -- --nocapture --test-threads 1
	if command -v cargo-fuzz >/dev/null && rustup toolchain list | grep -q nightly; then \
	  cargo +nightly fuzz run --fuzz-dir fuzz -O scene_parse fuzz/corpus/scene_parse -- -max_total_time=60 && \
	  cargo +nightly fuzz run --fuzz-dir fuzz -O model_load fuzz/corpus/model_load -- -max_total_time=60; \
	else echo "cargo-fuzz or a nightly toolchain is missing: libFuzzer runs skipped"; fi

soak: setup ## every scene at 10x particles for 20 000 steps with a mouse drag; PBF scenes 20 000 substeps (slow)
	$(PY) scripts/soak.py
	PBF_SCENE_STEPS=20000 $(CARGO) test --release -q -p isotrack-core --test pbf_scenes -- --nocapture

lint: setup ## rustfmt, clippy on every crate (the bindings too), ruff — one line width (120)
	$(CARGO) fmt --all --check
	$(CARGO) clippy --release -q --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests scripts examples

clean: ## remove build outputs
	rm -rf target $(VENV) demo
