# A plant: several bench daemons recording into one shared PostgreSQL registry.
#
# Here all benches run on one host that has several I2C buses (a Raspberry Pi 4 or 5
# with dtoverlay=i2c3 and dtoverlay=i2c4 in config.txt adds /dev/i2c-3 and /dev/i2c-4).
# Benches on separate Pis run the same service block there and point
# ICOCAL_STORE__URL at the registry host instead of `registry`.
#
# Before the first `docker compose up -d` (in this directory), see docs/deploy.md:
#   .env                    REGISTRY_PASSWORD=... and I2C_GID=$(getent group i2c | cut -d: -f3)
#   secrets/icocal-tokens   [[auth.tokens]] lines from `icocal token new`, readable by
#                           the container user (chgrp 10001, chmod 0640)

x-bench: &bench
  image: icocal:latest
  build:
    context: ../..
  restart: unless-stopped
  depends_on:
    registry:
      condition: service_healthy
  # The host's numeric i2c group id: names inside the image do not match the host's.
  group_add:
    - "${I2C_GID:?set I2C_GID in .env to the host's i2c group id}"
  # Docker secrets appear in /run/secrets, which the image names as its
  # CREDENTIALS_DIRECTORY, so this is read like the systemd credential.
  secrets:
    - source: bench-tokens
      target: icocal-tokens
  stop_grace_period: 30s

x-registry-url: &registry-url "postgresql+psycopg://icocal:${REGISTRY_PASSWORD:?set REGISTRY_PASSWORD in .env}@registry:5432/icocal"

services:
  registry:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_DB: icocal
      POSTGRES_USER: icocal
      POSTGRES_PASSWORD: "${REGISTRY_PASSWORD:?set REGISTRY_PASSWORD in .env}"
    volumes:
      - registry-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready --username=icocal --dbname=icocal"]
      interval: 5s
      timeout: 5s
      retries: 12
    # No ports: only the benches on this network reach the registry. Publish 5432
    # (bound to the plant network's address) for benches on other hosts.

  bench-line1:
    <<: *bench
    devices:
      - /dev/i2c-1:/dev/i2c-1
    environment:
      ICOCAL_BENCH_ID: line1-bench
      ICOCAL_FIXTURE_ID: ico-0001
      ICOCAL_STORE__URL: *registry-url
      ICOCAL_HARDWARE__BUSES: '["/dev/i2c-1"]'
    volumes:
      - line1-state:/var/lib/icocal
    ports:
      - "8155:8155"

  bench-line2:
    <<: *bench
    devices:
      - /dev/i2c-3:/dev/i2c-3
    environment:
      ICOCAL_BENCH_ID: line2-bench
      ICOCAL_FIXTURE_ID: ico-0002
      ICOCAL_STORE__URL: *registry-url
      ICOCAL_HARDWARE__BUSES: '["/dev/i2c-3"]'
    volumes:
      - line2-state:/var/lib/icocal
    ports:
      - "8156:8155"

  bench-line3:
    <<: *bench
    devices:
      - /dev/i2c-4:/dev/i2c-4
    environment:
      ICOCAL_BENCH_ID: line3-bench
      ICOCAL_FIXTURE_ID: ico-0003
      ICOCAL_STORE__URL: *registry-url
      ICOCAL_HARDWARE__BUSES: '["/dev/i2c-4"]'
      # A TCA9548A at 0x70 on this bus, switched by icocal (no kernel mux driver).
      ICOCAL_HARDWARE__MUX_ADDRESSES: "[112]"
    volumes:
      - line3-state:/var/lib/icocal
    ports:
      - "8157:8155"

secrets:
  bench-tokens:
    file: ./secrets/icocal-tokens

volumes:
  registry-data:
  line1-state:
  line2-state:
  line3-state:
