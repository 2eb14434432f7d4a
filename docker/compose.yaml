# The scaled-out stack: the web app, job workers, PostgreSQL and Redis, one shared data volume.
#   docker compose -f docker/compose.yaml up --build -d            ->  http://127.0.0.1:8000
#   docker compose -f docker/compose.yaml up -d --scale worker=3   (more workers)
# The app migrates the database before serving (docker/entrypoint.sh) and sends each new job to Redis;
# the workers (`groundrisk worker`) run the jobs on the same database and files. docs/deploy.md: "Scaling out".
x-groundrisk: &groundrisk
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: groundrisk:local
  volumes:
    - groundrisk-data:/data
  environment:
    GROUNDRISK_DATA_DIR: /data
    GROUNDRISK_DATABASE_URL: postgresql+psycopg://groundrisk:groundrisk@postgres:5432/groundrisk
    GROUNDRISK_QUEUE: celery
    GROUNDRISK_BROKER_URL: redis://redis:6379/0
    GROUNDRISK_THREADS: "2"
  restart: unless-stopped

services:
  app:
    <<: *groundrisk
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 60s

  worker:
    <<: *groundrisk
    command: ["worker", "--concurrency", "1"]
    depends_on:
      app:
        condition: service_healthy  # the app has migrated the database
      redis:
        condition: service_healthy
    stop_grace_period: 60s  # a running video stops before its next frame and goes back to the queue

  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: groundrisk
      POSTGRES_PASSWORD: groundrisk
      POSTGRES_DB: groundrisk
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U groundrisk -d groundrisk"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  redis:
    image: redis:7
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

volumes:
  groundrisk-data:
  postgres-data:
