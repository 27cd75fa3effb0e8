# The two commands a new user needs (see README.md). Each does its own set-up.
export XDG_RUNTIME_DIR ?= $(shell mkdir -p /tmp/vantage-xdg && echo /tmp/vantage-xdg)
CARGO ?= cargo

.PHONY: deps demo test lint fmt

deps:
	bash scripts/install-deps

demo: deps
	$(CARGO) run --release -p vantage-cli --bin vantage -- demo

test: deps
	$(CARGO) build --workspace --all-targets
	$(CARGO) test --workspace -- --test-threads=2
	$(CARGO) test --workspace --benches

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
