# A fleet: several Calwatch daemons (one per site or group of rigs) sharing one PostgreSQL, so
# operators get one history. Each daemon has its own config (its rigs) and its own spool volume.
#   cd deploy && POSTGRES_PASSWORD=... docker compose up -d
# Status page: http://localhost:8000/ (site a), http://localhost:8001/ (site b);
# Prometheus http://localhost:9090 (rules: prometheus-rules.yml); Grafana http://localhost:3000.
name: calwatch

x-calwatch: &calwatch
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: calwatch:latest
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: calwatch
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-calwatch}
      POSTGRES_DB: calwatch
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U calwatch -d calwatch"]
      interval: 5s
      timeout: 3s
      retries: 10

  calwatch-site-a:
    <<: *calwatch
    environment:
      CALWATCH_DATABASE_URL: postgresql+psycopg://calwatch:${POSTGRES_PASSWORD:-calwatch}@postgres:5432/calwatch
      CALWATCH_PUBLIC_URL: http://localhost:8000
    volumes:
      - ./site-a.yaml:/etc/calwatch/calwatch.yaml:ro
      - spool-a:/var/lib/calwatch
    ports:
      - "8000:8000"

  calwatch-site-b:
    <<: *calwatch
    environment:
      CALWATCH_DATABASE_URL: postgresql+psycopg://calwatch:${POSTGRES_PASSWORD:-calwatch}@postgres:5432/calwatch
      CALWATCH_PUBLIC_URL: http://localhost:8001
    volumes:
      - ./site-b.yaml:/etc/calwatch/calwatch.yaml:ro
      - spool-b:/var/lib/calwatch
    ports:
      - "8001:8000"

  prometheus:
    image: prom/prometheus:v2.55.0
    restart: unless-stopped
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus-rules.yml:/etc/prometheus/calwatch-rules.yml:ro
    ports:
      - "9090:9090"

  grafana:
    image: grafana/grafana:11.3.0
    restart: unless-stopped
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/calwatch-dashboard.json:/var/lib/grafana/dashboards/calwatch.json:ro
    ports:
      - "3000:3000"

volumes:
  pgdata:
  spool-a:
  spool-b:
