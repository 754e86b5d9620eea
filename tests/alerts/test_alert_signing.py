"""Standard Webhooks signing, checked by the independent ``standardwebhooks`` package."""

from __future__ import annotations

import base64
from datetime import UTC, datetime

import pytest
import standardwebhooks

from service.alerts.signing import WebhookSecret, signed_headers
from service.errors import InvalidConfig

SECRET = "whsec_" + base64.b64encode(bytes(range(32))).decode()


def test_signature_verifies_with_the_reference_implementation() -> None:
    now = datetime.now(tz=UTC).timestamp()
    body = '{"type":"calwatch.alert.firing","data":{"summary":"drift 2.5 mm — über"}}'.encode()
    headers = signed_headers(WebhookSecret.parse(SECRET), "al-1.firing", now, body)
    assert headers["webhook-id"] == "al-1.firing"
    assert headers["webhook-timestamp"] == str(int(now))
    assert standardwebhooks.Webhook(SECRET).verify(body, headers)["type"] == "calwatch.alert.firing"
    tampered = body.replace(b"2.5", b"0.5")
    with pytest.raises(standardwebhooks.webhooks.WebhookVerificationError):
        standardwebhooks.Webhook(SECRET).verify(tampered, headers)
    other = "whsec_" + base64.b64encode(bytes(32)).decode()
    with pytest.raises(standardwebhooks.webhooks.WebhookVerificationError):
        standardwebhooks.Webhook(other).verify(body, headers)


def test_unpadded_base64_secret_is_accepted() -> None:
    key = bytes(range(25))  # base64 of 25 bytes ends in '=='
    text = "whsec_" + base64.b64encode(key).decode().rstrip("=")
    assert WebhookSecret.parse(text).key == key


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("abc" + SECRET, "starts with 'whsec_'"),
        ("whsec_not base64!!", "must be base64"),
        ("whsec_" + base64.b64encode(b"short").decode(), "decodes to 5 bytes"),
    ],
)
def test_bad_secrets_say_what_to_fix(text: str, why: str) -> None:
    with pytest.raises(InvalidConfig, match=why) as e:
        WebhookSecret.parse(text, config_key="alerts[1].secret")
    assert e.value.key == "alerts[1].secret"
    assert SECRET[12:30] not in str(e.value)  # the secret is not echoed in full


def test_the_key_is_not_in_its_repr() -> None:
    assert "key" not in repr(WebhookSecret.parse(SECRET)).split("(", 1)[1]
