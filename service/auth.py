"""Optional API keys (``FUSION_API_KEYS``) and who a request is.

With no keys configured every caller is the same principal, ``ANONYMOUS``, and nothing is checked. With
keys, a ``/v1`` request (and ``/metrics`` with ``FUSION_METRICS_REQUIRE_KEY``) must carry
``Authorization: Bearer <key>``; its principal is then the SHA-256 of the key, which is what the map store
records as a map's owner (the key itself is never stored). The key is compared with every configured key
by ``hmac.compare_digest``, all of them every time, so the answer's timing does not tell which or how much
of a key matched.

The rule for maps (docs/reliability.md): you can use a map if you have its content or its owner's key.
Uploading a map (or planning with it multipart, single-shot) makes the caller one of its owners (201 when
it is new to the caller, whoever else holds it); reading,
planning on or deleting it by id needs one of its owners' keys, and anyone else gets 404 ``map_not_found``
(not 403, so map ids cannot be probed). Deleting removes only the caller's ownership; the map goes when
its last owner lets go.
"""

from __future__ import annotations

import hashlib
import hmac

ANONYMOUS = "anonymous"


def principal_of(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


class ApiKeys:
    def __init__(self, keys: list[str], *, metrics_require_key: bool = False, metrics_key: str | None = None) -> None:
        self._keys = [k.encode() for k in keys]
        self.enabled = bool(self._keys)
        # the operator's key: /metrics totals span every tenant, so no tenant key may open it
        self._metrics_key = metrics_key.encode() if metrics_key else None
        self.metrics_require_key = metrics_require_key and self.enabled and self._metrics_key is None

    def protects(self, path: str) -> bool:
        if not self.enabled:
            return False
        if path == "/v1" or path.startswith("/v1/"):
            return True
        return self.metrics_require_key and path == "/metrics"

    def metrics_allowed(self, authorization: bytes | None) -> bool:
        """Whether a /metrics request may read the metrics: always, unless the operator's key is set."""
        if self._metrics_key is None:
            return True
        scheme, _, given = (authorization or b"").partition(b" ")
        return scheme.lower() == b"bearer" and hmac.compare_digest(given.strip(), self._metrics_key)

    def principal(self, authorization: bytes | None) -> str | None:
        """The caller's principal, or None when the header holds no valid key (keys on)."""
        if not self.enabled:
            return ANONYMOUS
        if not authorization:
            return None
        scheme, _, given = authorization.partition(b" ")
        if scheme.lower() != b"bearer":
            return None
        given = given.strip()
        ok = False
        for key in self._keys:  # no early exit: the time does not depend on which key matched
            ok |= hmac.compare_digest(given, key)
        return principal_of(given.decode("latin-1")) if ok else None
