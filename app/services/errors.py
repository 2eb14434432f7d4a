"""Domain errors raised by services; ``app.main`` turns them into JSON ``{"detail": ...}`` responses."""


class ServiceError(Exception):
    status_code = 400

    def __init__(self, detail: str, **extra):
        super().__init__(detail)
        self.detail = detail
        self.extra = extra  # more JSON fields of the response (e.g. the newer label of a 409)


class NotFound(ServiceError):
    status_code = 404


class Invalid(ServiceError):
    status_code = 422


class Conflict(ServiceError):
    status_code = 409
