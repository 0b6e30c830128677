"""The operator token: only a page opened with it may take control of the dashboard.

Each start draws a new random token and prints it in the dashboard's URL
(``http://HOST:PORT/?token=...``). A page opened without it (or with a wrong one) can watch,
never take control; the comparison is constant-time (:func:`hmac.compare_digest`). The token
is required on loopback too: every local user and every local program can reach 127.0.0.1.

How the server learns a page's token: viser 1.1 does not give the server a client's page URL
(its client opens the websocket at the page's address with the query stripped, and
``ClientHandle`` carries no request), so the page hands it over through viser's public
localStorage API. On connect the server writes a marker under a key of this connection's own
and has the page replace the marker with its ``token`` query parameter (a short script, sent
with viser's ``RunJavascriptMessage``, the message ``add_plotly`` uses: the one private viser
API here); on "Take control" the server reads the key back and removes it. A page that never ran
the script reads as having no token. A token text field in the panel would need no script, but
would make ``make demo`` two steps (copy the token from the terminal, paste it), where the
printed URL is one.
"""

from __future__ import annotations

import hmac
import json
import secrets

import viser
from viser import _messages

TOKEN_PARAM = "token"
"""The URL query parameter that carries the token."""
TOKEN_BYTES = 24
"""Random bytes in a token (192 bits; URL-safe base64 of them)."""
READ_TIMEOUT_S = 5.0
"""How long "Take control" waits for the page to answer with its token, s."""
_MARK = "groundstation:no-answer"
"""What the key holds until the page's script has run."""


def new_token() -> str:
    """A fresh random operator token."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def token_matches(given: str | None, token: str) -> bool:
    """True if ``given`` is ``token`` (constant-time in the compared bytes)."""
    if not given:
        return False
    return hmac.compare_digest(given.encode(), token.encode())


class PageToken:
    """The token of one client's page, asked for on connect, read on demand (see the module doc)."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self._client = client
        self._key = f"groundstation-operator-token-{secrets.token_hex(8)}"

    def ask(self) -> None:
        """Have the page store its URL's token under this connection's key (no wait)."""
        self._client.local_storage.set_item(self._key, _MARK)
        # The key's browser-side name has viser's prefix: the script finds it by suffix and mark.
        source = (
            "try {"
            f" const t = new URLSearchParams(window.location.search).get({json.dumps(TOKEN_PARAM)})"
            ' ?? "";'
            " for (const k of Object.keys(window.localStorage)) {"
            f"  if (k.endsWith({json.dumps(self._key)})"
            f" && window.localStorage.getItem(k) === {json.dumps(_MARK)})"
            "   window.localStorage.setItem(k, t);"
            " }"
            "} catch (e) {}"
        )
        self._client._websock_connection.queue_message(_messages.RunJavascriptMessage(source))

    def read(self, timeout_s: float = READ_TIMEOUT_S) -> str | None:
        """The page's token (None: none, or the page did not answer); removes the key."""
        try:
            value = self._client.local_storage.get_item(self._key, timeout=timeout_s)
        except (RuntimeError, TimeoutError):
            return None
        self._client.local_storage.remove_item(self._key)
        return None if value is None or value == _MARK else value
