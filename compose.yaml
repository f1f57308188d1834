# Multi-host deployment of Canopy. Not runnable on the development machines (no Docker engine):
# tests/test_compose.py parses this file and checks every service, image, port, volume and
# dependency for consistency, and that every `canopy ...` command a service runs exists.
# Run elsewhere with:  docker compose up --build
# Services are added here as the capabilities they run land (ingest workers, trainer, viewer and
# simulated facilities follow with their issues).
name: canopy

x-canopy-env: &canopy-env
  DATABASE_URL: postgresql://canopy:canopy@db:5432/canopy
  CANOPY_HOME: /data
  CANOPY_ZENOH_MODE: client
  CANOPY_ZENOH_CONNECT: '["tcp/zenoh:7447"]'
  # MCAP archive in the objectstore service's bucket (docs/ingest.md, "Object store"); the
  # credentials are MinIO's root user below: give a deployment its own access key instead.
  CANOPY_ARCHIVE_URL: s3://canopy-archive
  CANOPY_S3_ENDPOINT_URL: http://objectstore:9000
  AWS_ACCESS_KEY_ID: canopy
  AWS_SECRET_ACCESS_KEY: canopy-secret

services:
  db:
    image: timescale/timescaledb:2.17.2-pg16
    environment:
      POSTGRES_USER: canopy
      POSTGRES_PASSWORD: canopy
      POSTGRES_DB: canopy
    ports: ["5432:5432"]
    volumes: ["pgdata:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U canopy -d canopy"]
      interval: 5s
      retries: 20

  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--rest-http-port", "8000"]
    ports: ["7447:7447", "8001:8000"]

  objectstore:
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: canopy
      MINIO_ROOT_PASSWORD: canopy-secret
    ports: ["9000:9000", "9001:9001"]
    volumes: ["objects:/data"]

  migrate:
    build: .
    command: ["canopy", "db", "upgrade"]
    environment: *canopy-env
    depends_on:
      db: {condition: service_healthy}

  archive-init:
    build: .
    command: ["canopy", "archive", "check", "--create-bucket", "--wait", "60"]
    environment: *canopy-env
    depends_on:
      objectstore: {condition: service_started}

  api:
    build: .
    command: ["canopy", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment: *canopy-env
    ports: ["8000:8000"]
    volumes: ["canopy-home:/data"]
    depends_on:
      migrate: {condition: service_completed_successfully}
      zenoh: {condition: service_started}
      archive-init: {condition: service_completed_successfully}

  # Live ingest scaled out: two workers behind the router, each with its share of the key space
  # (docs/ingest.md, "How it scales"): the demo fleet's four facilities, two each.
  ingest-live-a:
    build: .
    command: ["canopy", "ingest-live", "run", "--mode", "client", "--connect", "tcp/zenoh:7447",
              "--facility", "demo-oh-vertical", "--facility", "demo-mi-greenhouse"]
    environment: *canopy-env
    volumes: ["canopy-home:/data"]
    depends_on:
      migrate: {condition: service_completed_successfully}
      zenoh: {condition: service_started}
      archive-init: {condition: service_completed_successfully}

  ingest-live-b:
    build: .
    command: ["canopy", "ingest-live", "run", "--mode", "client", "--connect", "tcp/zenoh:7447",
              "--facility", "demo-fl-lettuce", "--facility", "demo-nv-flower"]
    environment: *canopy-env
    volumes: ["canopy-home:/data"]
    depends_on:
      migrate: {condition: service_completed_successfully}
      zenoh: {condition: service_started}
      archive-init: {condition: service_completed_successfully}

volumes:
  pgdata: {}
  objects: {}
  canopy-home: {}
