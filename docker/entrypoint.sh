#!/bin/sh
# Migrate the database first, then serve; extra arguments go to `groundrisk serve`.
set -e
groundrisk db upgrade
exec groundrisk serve --host "${GROUNDRISK_HOST:-0.0.0.0}" --port "${GROUNDRISK_PORT:-8000}" "$@"
