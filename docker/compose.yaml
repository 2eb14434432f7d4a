# docker compose -f docker/compose.yaml up --build   ->  http://127.0.0.1:8000
# The app runs its embedded worker and SQLite in the /data volume.
services:
  app:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - groundrisk-data:/data
    environment:
      GROUNDRISK_DATA_DIR: /data
volumes:
  groundrisk-data:
