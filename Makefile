# The two commands of the README, plus helpers. Each target installs the native parts first
# (scripts/setup-deps is idempotent and reuses its cache), so a fresh clone needs nothing else.
SHELL := /bin/bash
CARGO ?= cargo
ARGS ?=

.PHONY: train test test-timing deps doctor bench fmt lint

deps:
	scripts/setup-deps

## The main job: set up, build (release), train cartpole_swingup from pixels with the defaults.
train: deps
	$(CARGO) build --release --locked
	$${CARGO_TARGET_DIR:-target}/release/ddpg-pixels train cartpole_swingup $(ARGS)

## The whole test suite: set up, build, run every test, then the Slurm sweep on a real
## single-node cluster.
test: deps
	$(CARGO) test --locked --no-fail-fast
	scripts/slurm-test

## The tests that depend on thread timing (the actor thread learning) or spin every core (the
## thread share under load), kept out of `make test`.
test-timing: deps
	$(CARGO) test --locked --test cli -- --ignored

doctor: deps
	$(CARGO) run --release --locked -- doctor

bench: deps
	$(CARGO) bench --locked $(ARGS)

fmt:
	$(CARGO) fmt --all

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --all-targets --locked -- -D warnings
