"""The base of every expected, domain-level failure: a bad input, a refused operation, a setting, a model card,
a risk table or decision rule, an image or video that cannot be read, a backup. The edges turn a
:class:`DomainError` into one clear message (the CLI: one line and exit 2; the web app: a 4xx answer for a
service's refusal) and treat anything else as a bug."""


class DomainError(Exception):
    """An expected failure whose message is written for the user."""
