# A rig server with the simulated rig, writing its runs to a shared PostgreSQL.
#   docker compose -f docker/compose.yaml up --build
# The operator token is printed in the server's log at first start (docker compose logs hfrr)
# and kept in the hfrr-data volume.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: hfrr
      POSTGRES_PASSWORD: hfrr-change-me
      POSTGRES_DB: hfrr
    volumes:
      - pg-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U hfrr -d hfrr"]
      interval: 5s
      timeout: 3s
      retries: 20

  hfrr:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    environment:
      HFRR_RIG: sim
      HFRR_RIG_ID: rig-a
      HFRR_DATABASE_URL: postgresql+psycopg://hfrr:hfrr-change-me@postgres:5432/hfrr
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - hfrr-data:/data
    depends_on:
      postgres:
        condition: service_healthy
    restart: unless-stopped

  # The same server on the real rig: the DSP on a USB-serial adapter passed through.
  # hfrr-serial:
  #   build:
  #     context: ..
  #     dockerfile: docker/Dockerfile
  #   command: ["hfrr", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data",
  #             "--rig", "serial", "--port-url", "/dev/ttyUSB0"]
  #   environment:
  #     HFRR_RIG_ID: rig-b
  #     HFRR_DATABASE_URL: postgresql+psycopg://hfrr:hfrr-change-me@postgres:5432/hfrr
  #   devices:
  #     - "/dev/ttyUSB0:/dev/ttyUSB0"
  #   group_add:
  #     - dialout
  #   ports:
  #     - "127.0.0.1:8001:8000"
  #   volumes:
  #     - hfrr-serial-data:/data
  #   depends_on:
  #     postgres:
  #       condition: service_healthy

volumes:
  pg-data:
  hfrr-data:
  # hfrr-serial-data:
