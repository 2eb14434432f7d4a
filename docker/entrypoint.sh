#!/bin/sh
# The image's entry point: migrate the database first, then serve (extra arguments go to `groundrisk serve`),
# or with `worker` as the first argument run a job worker (GROUNDRISK_QUEUE=celery; arguments go to
# `groundrisk worker`).
set -e
groundrisk db upgrade
if [ "${1:-}" = worker ]; then
  shift
  exec groundrisk worker "$@"
fi
exec groundrisk serve --host "${GROUNDRISK_HOST:-0.0.0.0}" --port "${GROUNDRISK_PORT:-8000}" "$@"
