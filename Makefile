# posebridge. `make run` serves on the embedded defaults; `make test` runs every check.
# Everything needed is installed by these targets, idempotently, inside the tree.

CARGO ?= cargo
PYTHON ?= python3
BIN := target/release/posebridge

.PHONY: setup build run test lint bench bench-mediapipe models fixtures clean

## Install the ONNX Runtime shared library (from the PyPI onnxruntime wheel) into .local/.
setup:
	@./tools/setup_onnxruntime.sh

build: setup
	$(CARGO) build --release --locked

## Build and serve REST on 0.0.0.0:8080 (POSEBRIDGE_HTTP_ADDR or --http-addr to change).
run: build
	$(BIN) serve

## Formatting, lints and the whole test suite (unit, doc and integration tests on the real models).
test: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
	$(CARGO) test --workspace --locked

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings

## In-process pipeline against the bare ONNX sessions, side by side (docs/performance.md).
bench: build
	$(BIN) bench --frames tests/fixtures/pose

## MediaPipe's own Python package on the same frames (needs the reference venv: make fixtures).
bench-mediapipe: tools/.venv-reference/.done
	tools/.venv-reference/bin/python tools/bench_mediapipe.py tests/fixtures/pose

tools/.venv-convert/.done: tools/requirements-convert.txt
	$(PYTHON) -m venv tools/.venv-convert
	tools/.venv-convert/bin/pip install -q -r tools/requirements-convert.txt
	touch $@

tools/.venv-reference/.done: tools/requirements-reference.txt
	$(PYTHON) -m venv tools/.venv-reference
	tools/.venv-reference/bin/pip install -q -r tools/requirements-reference.txt
	touch $@

## Re-convert the models from the mediapipe==0.10.14 wheel (outputs are committed; not needed to run).
models: tools/.venv-convert/.done
	tools/.venv-convert/bin/python tools/convert_models.py

## Re-generate the MediaPipe parity fixtures (outputs are committed; not needed to test).
fixtures: tools/.venv-reference/.done
	tools/.venv-reference/bin/python tools/make_pose_fixtures.py

clean:
	$(CARGO) clean
