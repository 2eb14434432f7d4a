"""The base of every expected, domain-level failure: a bad input, a refused operation, a setting, a model card,
a risk table or decision rule, an image or video that cannot be read, a backup. The edges turn a
:class:`DomainError` into one clear message (the CLI: one line and exit 2; the web app: a 4xx answer for a
service's refusal) and treat anything else as a bug.

:class:`ServiceError` and its kinds carry the HTTP status the web app answers with (``app.error_pages``); the
services and the map engine (``app.maps``) raise them, and nothing here knows of HTTP itself."""


class DomainError(Exception):
    """An expected failure whose message is written for the user."""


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
