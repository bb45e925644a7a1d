"""Errors of the MQTT publisher. A broker that is down or refuses us is not one of them:
that is a state (`BrokerState`), shown in /v1/health, and the outbox keeps the messages."""

from __future__ import annotations

from icocal.errors import IcocalError


class PublishError(IcocalError):
    """Base of the publisher's errors."""


class BrokerSetupError(PublishError):
    """The connection cannot even be set up (e.g. the TLS CA file cannot be read)."""
