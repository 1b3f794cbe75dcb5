# rigtransfer job service: multi-stage build, small runtime image, non-root user, one data
# volume, health check.
#
#   docker build -t rigtransfer .
#   docker run -p 8080:8080 -v rigtransfer-data:/data rigtransfer
#   docker exec <container> cat /data/api-token      # the generated token, if none is set
#
# Scale-out: run the same image as `serve --no-worker` and `worker` with
# RIGTRANSFER_DATABASE_URL=postgres://... and RIGTRANSFER_STORAGE=s3://bucket/prefix.

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src src
COPY migrations migrations
COPY benches benches
COPY tests tests
COPY examples examples
RUN cargo build --release --locked --bin rigtransfer \
    && strip target/release/rigtransfer

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin rigtransfer \
    && mkdir -p /data && chown rigtransfer /data
COPY --from=build /src/target/release/rigtransfer /usr/local/bin/rigtransfer
COPY --from=build /src/examples /usr/share/rigtransfer/examples
USER rigtransfer
WORKDIR /data
VOLUME ["/data"]
ENV RIGTRANSFER_DATA_DIR=/data \
    RIGTRANSFER_LISTEN=0.0.0.0:8080 \
    RIGTRANSFER_LOG_FORMAT=json
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=3s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/readyz >/dev/null || exit 1
STOPSIGNAL SIGTERM
ENTRYPOINT ["rigtransfer"]
CMD ["serve"]
