"""Domain errors raised by services; ``app.error_pages`` turns them into JSON ``{"detail": ...}`` responses."""

from app.errors import DomainError


class ServiceError(DomainError):
    status_code = 400

    def __init__(self, detail: str, **extra):
        super().__init__(detail)
        self.detail = detail
        self.extra = extra  # more JSON fields of the response (e.g. the newer label of a 409)


class NotFound(ServiceError):
    status_code = 404


class Forbidden(ServiceError):
    """The caller's role may use the route but not on this object (e.g. cancel an admin's retrain)."""

    status_code = 403


class Invalid(ServiceError):
    status_code = 422


class Conflict(ServiceError):
    status_code = 409
