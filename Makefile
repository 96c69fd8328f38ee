# posebridge. `make run` serves on the embedded defaults; `make test` runs every check.
# Everything needed is installed by these targets, idempotently, inside the tree.

CARGO ?= cargo
PYTHON ?= python3
BIN := target/release/posebridge

.PHONY: setup console-vendor console-check console-venv console-test-deps bench-console grpc-venv ros2-venv deploy-venv schemathesis-venv schemathesis openapi verify-deploy build run test lint bench bench-dct bench-teleop bench-mediapipe bench-compare models fixtures ik-data ik-data2 ik-train ik-calibrate ik-tune-margin ik-eval clean

## Install the runtimes into .local/ (ONNX Runtime and OpenVINO, from their PyPI wheels)
## and, from Debian's packages when missing, nasm (for libjpeg-turbo's SIMD decoder) and
## nginx (the router the cross-replica test runs: tests/it/replicas.rs).
setup:
	@./tools/setup_onnxruntime.sh
	@./tools/setup_openvino.sh
	@./tools/setup_nasm.sh
	@./tools/setup_nginx.sh

build: setup
	$(CARGO) build --release --locked

## Build and serve REST on 0.0.0.0:8080 (POSEBRIDGE_HTTP_ADDR or --http-addr to change).
run: build
	$(BIN) serve

## Lints, the whole test suite (unit, doc and integration tests on the real models), schemathesis
## against the live server (tools/schemathesis.sh) and the deploy checks.
test: setup grpc-venv ros2-venv deploy-venv schemathesis-venv console-test-deps console-check lint
	$(CARGO) test --workspace --locked
	tools/schemathesis.sh
	deploy/verify.sh

## Schemathesis, every check, against a live server and the committed docs/openapi.json
## (tools/schemathesis.sh; SCHEMATHESIS_EXAMPLES=n per operation, default 100).
schemathesis: setup schemathesis-venv
	$(CARGO) build --locked --bin posebridge
	tools/schemathesis.sh

schemathesis-venv: tools/.venv-schemathesis/.done

tools/.venv-schemathesis/.done: tools/requirements-schemathesis.txt
	$(PYTHON) -m venv tools/.venv-schemathesis
	tools/.venv-schemathesis/bin/pip install -q -r tools/requirements-schemathesis.txt
	touch $@

## Rewrite docs/openapi.json after a deliberate API change (a unit test holds it to the code).
openapi:
	UPDATE_OPENAPI=1 $(CARGO) test --lib --locked openapi

## The container layout, promtool, a real Prometheus scrape, dashboard/alert metric names,
## and the Kubernetes manifests against the API schemas (deploy/verify.sh).
verify-deploy: setup deploy-venv
	$(CARGO) build --locked --bin posebridge
	deploy/verify.sh

deploy-venv: tools/.venv-deploy/.done

tools/.venv-deploy/.done: tools/requirements-deploy.txt
	$(PYTHON) -m venv tools/.venv-deploy
	tools/.venv-deploy/bin/pip install -q -r tools/requirements-deploy.txt
	touch $@

## The operator console's three.js and urdf-loader: `npm ci` (console/package-lock.json) and
## copy the files it serves, with their licences, into console/vendor/ (committed, so that
## `cargo build` embeds them without npm). Run after changing console/package.json.
console-vendor:
	tools/vendor_console.sh

## The committed console/vendor/ is what the lockfile installs.
console-check:
	tools/vendor_console.sh --check

## The console's browser test: Debian's chromium (apt-get, as root) and Playwright for Python
## pointed at it (no browser download).
console-test-deps: console-venv
	@./tools/setup_chromium.sh

console-venv: tools/.venv-console/.done

tools/.venv-console/.done: tools/requirements-console.txt
	$(PYTHON) -m venv tools/.venv-console
	PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 tools/.venv-console/bin/pip install -q -r tools/requirements-console.txt
	touch $@

## Capture-to-command latency of the console in Chromium at 15 and 30 fps (docs/performance.md).
bench-console: setup console-test-deps
	$(CARGO) test --release --locked --test it console_browser::latency -- --ignored --nocapture

## The Python grpcio client the gRPC tests drive (tests/it/grpc_python.rs).
grpc-venv: tools/.venv-grpc/.done

tools/.venv-grpc/.done: tools/requirements-grpc.txt
	$(PYTHON) -m venv tools/.venv-grpc
	tools/.venv-grpc/bin/pip install -q -r tools/requirements-grpc.txt
	touch $@

## The Cyclone DDS peer the ROS 2 bridge's tests talk to (posebridge-ros2/tests/dds.rs).
ros2-venv: tools/.venv-ros2/.done

tools/.venv-ros2/.done: tools/requirements-ros2.txt
	$(PYTHON) -m venv tools/.venv-ros2
	tools/.venv-ros2/bin/pip install -q -r tools/requirements-ros2.txt
	touch $@

## Formatting (rustfmt.toml), clippy (clippy.toml) and rustdoc (broken intra-doc links),
## warnings as errors.
lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --no-deps --locked --lib

## In-process pipeline against the bare ONNX sessions, side by side (docs/performance.md).
bench: build
	$(BIN) bench --frames tests/fixtures/pose

## DCT-scaled JPEG decoding (the fast tiers) against the full decode: speed and keypoint
## error on enlarged fixture frames (docs/performance.md).
bench-dct: build
	$(BIN) bench --frames tests/fixtures/pose --dct 640

## Teleop stream latency: 1, 2, 4 streams at 30 fps, tracked vs detector every frame.
bench-teleop: setup
	loadtest/teleop.sh 10

## MediaPipe's own Python package on the same frames (needs the reference venv: make fixtures).
bench-mediapipe: tools/.venv-reference/.done
	tools/.venv-reference/bin/python tools/bench_mediapipe.py tests/fixtures/pose

## MediaPipe (static/tracking, 1 and 2 processes) and posebridge (each backend and tier: REST
## closed loop, in-process limit; 1/2/4 teleop streams with and without the teleop lane) on
## the same frames in one sitting, interleaved; writes its table and docs/bench-compare.svg
## into docs/performance.md (tools/bench_compare.py; COMPARE_ROUNDS, COMPARE_SECONDS to change).
COMPARE_ROUNDS ?= 3
COMPARE_SECONDS ?= 5
bench-compare: setup tools/.venv-reference/.done
	$(CARGO) build --release --locked --workspace --bins --example teleop_client
	tools/.venv-reference/bin/python tools/bench_compare.py --rounds $(COMPARE_ROUNDS) --seconds $(COMPARE_SECONDS)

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

tools/.venv-train/.done: tools/requirements-train.txt
	$(PYTHON) -m venv tools/.venv-train
	tools/.venv-train/bin/pip install -q -r tools/requirements-train.txt
	touch $@

## Regenerate the IK hold-out sets (committed), the training set and the calibration slice
## (.local/, not committed).
ik-data: tools/.venv-train/.done
	tools/.venv-train/bin/python tools/ik_data.py --out tests/fixtures/ik
	mv tests/fixtures/ik/train.npz .local/ik_train.npz
	mv tests/fixtures/ik/calibration.json .local/ik_calibration.json

## The second, independently written generator (issue 17): hold-outs (committed), its own
## training set (.local/, not committed) and its self-check.
ik-data2: tools/.venv-train/.done
	tools/.venv-train/bin/python tools/ik_gen2.py --out tests/fixtures/ik2 --self-check
	tools/.venv-train/bin/python tools/ik_gen2.py --train 200000 --train-out .local/ik2_train.npz
	tools/.venv-train/bin/python tools/ik_gen2.py --seed 5555 --out .local/ik2_tune

## Retrain the elbow MLPs (seeded) into models/ and the manifest.
ik-train: tools/.venv-train/.done
	OPENBLAS_NUM_THREADS=1 nice -n 10 tools/.venv-train/bin/python tools/train_ik_mlp.py --data .local/ik_train.npz --out models --only ik_mlp_thesis --thesis-epochs 10
	OPENBLAS_NUM_THREADS=1 nice -n 10 tools/.venv-train/bin/python tools/train_ik_mlp.py --data .local/ik_train.npz --out models --only ik_mlp_posebridge --epochs 12 --max-samples 1200000 --shoulder-placement 0.5 --swivel-share 0.3
	OPENBLAS_NUM_THREADS=1 nice -n 10 tools/.venv-train/bin/python tools/train_ik_mlp.py --data .local/ik_train.npz --out models --only ik_mlp_posebridge_seq --epochs 12 --max-samples 1200000 --shoulder-placement 0.5 --swivel-share 0.3

## Fit the served expected-error map on the calibration slice (make ik-data); the printed
## knots go into src/ik/expected_error.rs (SERVED_KNOTS).
ik-calibrate: build
	$(BIN) ik-eval --calibrate .local/ik_calibration.json

## Choose the expected error's out-of-distribution margin (OUT_OF_DISTRIBUTION_MARGIN in
## src/ik/expected_error.rs) on tuning data only: the calibration slice (make ik-data) and
## the second generator's tuning seed (make ik-data2).
ik-tune-margin: build
	$(BIN) ik-eval --tune-margin .local/ik_calibration.json .local/ik2_tune

## Score every occlusion-fill method on the hold-out sets (docs/ik.md).
ik-eval: build
	$(BIN) ik-eval

clean:
	$(CARGO) clean
