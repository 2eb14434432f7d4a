# CPU image of the groundrisk server and job worker with the shipped model (runtime dependencies, PostgreSQL
# and Redis clients included). Build from the repository root:
#   docker build -f docker/Dockerfile -t groundrisk .
#   docker run groundrisk             -> migrate, then serve on :8000
#   docker run groundrisk worker      -> migrate, then run jobs (GROUNDRISK_QUEUE=celery; docker/compose.yaml)
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglib2.0-0 libpango-1.0-0 libpangoft2-1.0-0 fonts-dejavu-core \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /srv/groundrisk
COPY pyproject.toml README.md alembic.ini ./
COPY app app
COPY migrations migrations
COPY static static
COPY templates templates
COPY docker/entrypoint.sh docker/entrypoint.sh
RUN pip install --no-cache-dir -e . && useradd --system --home /data groundrisk && mkdir -p /data \
 && chown groundrisk /data
USER groundrisk
ENV GROUNDRISK_DATA_DIR=/data GROUNDRISK_HOST=0.0.0.0
VOLUME /data
EXPOSE 8000
ENTRYPOINT ["docker/entrypoint.sh"]
