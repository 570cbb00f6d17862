# syntax=docker/dockerfile:1.7
# The multigrasp server image. Build from the repository root:
#   docker build -f deploy/docker/Dockerfile -t multigrasp:local .
# Targets: `runtime` (the server, default) and `loadgen` (multigrasp-loadgen).

ARG RUST_VERSION=1.95

# ---- build ------------------------------------------------------------------------------
FROM rust:${RUST_VERSION}-slim-bookworm AS build
WORKDIR /src
# Dependency caching through BuildKit cache mounts (cargo-chef is not available offline):
# the registry and target/ persist between builds, so a source edit recompiles only the
# workspace crates, and no manifest list has to be kept in step with the workspace.
# protobuf is compiled by protox (pure Rust) and TLS uses ring: gcc from the base image
# is the only native tool needed. The server is built without the developer tools (cargo
# feature `tools`: the simulator, the trainer, the client crate).
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,target=/src/target,sharing=locked \
    cargo build --release --locked -p multigrasp --bin multigrasp --no-default-features \
 && cargo build --release --locked -p multigrasp-clients --bin multigrasp-loadgen \
 && mkdir -p /out/bin /out/models \
 && cp target/release/multigrasp target/release/multigrasp-loadgen /out/bin/ \
 && if [ -d models ]; then cp -r models/. /out/models/; fi

# ---- runtime ----------------------------------------------------------------------------
# distroless/cc: glibc and libgcc_s (all the binary links, see `ldd`), no shell, no
# package manager; `nonroot` is uid 65532.
FROM gcr.io/distroless/cc-debian12:nonroot AS runtime
COPY --from=build /out/bin/multigrasp /usr/local/bin/multigrasp
# The default planner is the learned one (`planner.kind = "multigraspnet"`), serving the
# default model embedded in the binary (models/multigraspnet-default.safetensors). The
# checkpoints of models/ come along for `planner.multigraspnet.weights`; the analytic
# planner (`kind = "analytic"`) is compiled in too.
COPY --from=build /out/models /opt/multigrasp/models
COPY deploy/config/multigrasp.toml /etc/multigrasp/multigrasp.toml
ENV MULTIGRASP_CONFIG=/etc/multigrasp/multigrasp.toml \
    RUST_LOG=info
USER 65532:65532
# gRPC, Prometheus metrics, plaintext health.
EXPOSE 50051 9464 8081
# A grpc.health.v1 Check on the plaintext health port (exec form: there is no shell).
HEALTHCHECK --interval=10s --timeout=4s --start-period=10s --retries=3 \
    CMD ["/usr/local/bin/multigrasp", "health", "--timeout-ms", "3000"]
# SIGTERM starts the drain (NOT_SERVING, in-flight frames answered, shutdown_grace_ms).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/multigrasp"]
CMD ["serve"]

# ---- loadgen ----------------------------------------------------------------------------
FROM gcr.io/distroless/cc-debian12:nonroot AS loadgen
COPY --from=build /out/bin/multigrasp-loadgen /usr/local/bin/multigrasp-loadgen
USER 65532:65532
ENTRYPOINT ["/usr/local/bin/multigrasp-loadgen"]
