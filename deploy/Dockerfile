# Calwatch daemon image: non-root, one uvicorn worker (the scheduler must run once per daemon),
# a health check on /healthz. Build from the project root:
#   docker build -f deploy/Dockerfile -t calwatch .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    CALWATCH_MIGRATIONS_DIR=/opt/calwatch/migrations
RUN useradd --system --uid 10001 --create-home --home-dir /var/lib/calwatch \
      --shell /usr/sbin/nologin calwatch
WORKDIR /opt/calwatch
# dependencies first (a layer that survives source edits), then the source
COPY pyproject.toml README.md ./
COPY service ./service
RUN pip install --no-cache-dir .
COPY migrations ./migrations
COPY alembic.ini ./
COPY config ./config
RUN mkdir -p /etc/calwatch && cp config/example.yaml /etc/calwatch/calwatch.yaml \
    && chown -R calwatch:calwatch /var/lib/calwatch

USER 10001:10001
WORKDIR /var/lib/calwatch
VOLUME ["/var/lib/calwatch"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"]
STOPSIGNAL SIGTERM
CMD ["calwatch", "serve", "--config", "/etc/calwatch/calwatch.yaml", "--host", "0.0.0.0", "--port", "8000"]
