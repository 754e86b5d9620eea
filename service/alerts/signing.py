"""Standard Webhooks signing (v1.0.0, symmetric ``v1``).

``webhook-signature: v1,<base64 HMAC-SHA256 of "<webhook-id>.<webhook-timestamp>.<body>">``,
keyed by the bytes that the ``whsec_``-prefixed base64 secret decodes to. The timestamp is the
attempt's (unix seconds, integer), so each retry is signed afresh under the same id.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import math
from dataclasses import dataclass, field

from service.errors import InvalidConfig

SECRET_PREFIX = "whsec_"
#: Standard Webhooks recommends secrets of 24 to 64 bytes; shorter ones are refused.
MIN_SECRET_BYTES = 24
MAX_SECRET_BYTES = 64


@dataclass(frozen=True, slots=True)
class WebhookSecret:
    """The decoded signing key of one endpoint (never printed)."""

    key: bytes = field(repr=False)

    @classmethod
    def parse(cls, text: str, *, config_key: str = "alerts[].secret") -> WebhookSecret:
        """``whsec_<base64>`` to its key; a wrong secret names ``config_key`` and what to fix."""
        shown = f"{text[:10]}..." if len(text) > 10 else text
        if not text.startswith(SECRET_PREFIX):
            raise InvalidConfig(config_key, shown, "a webhook secret starts with 'whsec_'")
        b64 = text[len(SECRET_PREFIX) :]
        try:
            key = base64.b64decode(b64 + "=" * (-len(b64) % 4), validate=True)
        except (binascii.Error, ValueError):
            raise InvalidConfig(
                config_key, shown, "the part after 'whsec_' must be base64"
            ) from None
        if not MIN_SECRET_BYTES <= len(key) <= MAX_SECRET_BYTES:
            raise InvalidConfig(
                config_key,
                shown,
                f"the secret decodes to {len(key)} bytes; use {MIN_SECRET_BYTES} to "
                f"{MAX_SECRET_BYTES} (e.g. 'whsec_' + base64 of 32 random bytes)",
            )
        return cls(key)


def signature(secret: WebhookSecret, msg_id: str, timestamp_s: int, body: bytes) -> str:
    """The ``webhook-signature`` value of one attempt."""
    signed = f"{msg_id}.{timestamp_s}.".encode() + body
    mac = hmac.new(secret.key, signed, hashlib.sha256).digest()
    return "v1," + base64.b64encode(mac).decode("ascii")


def signed_headers(secret: WebhookSecret, msg_id: str, now_s: float, body: bytes) -> dict[str, str]:
    """The three Standard Webhooks headers for one attempt sent at ``now_s``."""
    if not math.isfinite(now_s):
        raise ValueError("now_s must be finite")
    ts = math.floor(now_s)
    return {
        "webhook-id": msg_id,
        "webhook-timestamp": str(ts),
        "webhook-signature": signature(secret, msg_id, ts, body),
    }
