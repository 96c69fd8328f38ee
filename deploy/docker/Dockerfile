# syntax=docker/dockerfile:1
# posebridge: build from the repository root with
#   docker build -f deploy/docker/Dockerfile -t posebridge .
#
# Stages: the Rust build; the ONNX Runtime and OpenVINO libraries taken from the same
# pinned PyPI wheels `make setup` uses (OpenVINO's CPU part only:
# deploy/docker/openvino_libs.sh); a small runtime that runs as non-root on a read-only root
# filesystem. The runtime layout (bin/, lib/, share/posebridge/{models,robots}) is what
# deploy/docker/assemble.sh builds locally, so the entrypoint and the library discovery
# are tested without docker (tests/deploy.sh).

ARG RUST_VERSION=1.95
ARG ORT_VERSION=1.31.1
ARG OV_VERSION=2026.5.0

FROM rust:${RUST_VERSION}-bookworm AS build
WORKDIR /src
COPY . .
# nasm assembles libjpeg-turbo's SIMD decoder (installed from Debian when missing).
RUN tools/setup_nasm.sh && cargo build --release --locked --bin posebridge

FROM python:3.11-slim-bookworm AS onnxruntime
ARG ORT_VERSION
WORKDIR /ort
COPY tools/setup_onnxruntime.sh tools/setup_onnxruntime.sh
RUN ORT_VERSION=${ORT_VERSION} tools/setup_onnxruntime.sh

FROM python:3.11-slim-bookworm AS openvino
ARG OV_VERSION
WORKDIR /ov
COPY tools/setup_openvino.sh tools/setup_openvino.sh
COPY deploy/docker/openvino_libs.sh deploy/docker/openvino_libs.sh
RUN OV_VERSION=${OV_VERSION} tools/setup_openvino.sh \
 && deploy/docker/openvino_libs.sh .local/openvino/lib /ov/cpu

FROM debian:bookworm-slim AS runtime
ARG ORT_VERSION
RUN apt-get update \
 && apt-get install -y --no-install-recommends libstdc++6 libgomp1 ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --no-create-home --shell /usr/sbin/nologin posebridge
COPY --from=build /src/target/release/posebridge /opt/posebridge/bin/posebridge
COPY --from=onnxruntime /ort/.local/onnxruntime/lib/ /opt/posebridge/lib/
COPY --from=openvino /ov/cpu/ /opt/posebridge/lib/
COPY models/ /opt/posebridge/share/posebridge/models/
COPY robots/ /opt/posebridge/share/posebridge/robots/
# Nothing is written at run time: logs go to stdout, so the root filesystem can be
# mounted read-only. The binary finds ../lib and ../share/posebridge on its own.
USER 10001:10001
WORKDIR /opt/posebridge
ENV POSEBRIDGE_LOG_FORMAT=json
EXPOSE 8080 50051 50052
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
  CMD ["/opt/posebridge/bin/posebridge", "probe", "--url", "http://127.0.0.1:8080/readyz"]
ENTRYPOINT ["/opt/posebridge/bin/posebridge"]
CMD ["serve"]
