# HFRR Dashboard server image: the simulated rig by default, a serial DSP with --rig serial.
# Build from the repository root:  docker build -f docker/Dockerfile -t hfrr-dashboard .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HFRR_HOST=0.0.0.0 \
    HFRR_PORT=8000 \
    HFRR_DATA_DIR=/data \
    HFRR_WEB_DIR=/app/web \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /app
COPY pyproject.toml README.md ./
COPY server ./server
COPY web ./web
# DL3013: this installs the project itself from the copied source, not a registry package.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[postgres]" \
    && useradd --create-home --uid 10001 --user-group hfrr \
    && mkdir -p /data \
    && chown hfrr:hfrr /data

USER 10001:10001
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"]
CMD ["hfrr", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
