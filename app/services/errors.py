"""The domain errors services raise (defined in :mod:`app.errors`, below the map engine that raises them too);
``app.error_pages`` turns them into JSON ``{"detail": ...}`` responses."""

from app.errors import Conflict, Forbidden, Invalid, NotFound, ServiceError

__all__ = ["Conflict", "Forbidden", "Invalid", "NotFound", "ServiceError"]
