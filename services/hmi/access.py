"""Who may use the HMI page: its token, the websocket's origin, and the refusals' counts and log lines.

Pure (no server, no bus); `services.hmi.server` asks these on every request::

    access = Access(hmi["token"], port)      # '' : a random token, made now
    access.url("http://127.0.0.1:8080/")     # 'http://127.0.0.1:8080/?token=...' (printed at start)
    access.allows(query_token, cookie)       # the token given in the address or kept in the cookie
    same_origin(origin, host)                # a websocket opened by the page itself (or by no browser)
    refusals.refuse("token", "...")          # counted; logged once, then at most every REFUSAL_LOG_S
    kept_token(token_path("", "h1", launch_id))   # under a launcher: the launch's random token, kept in a file

The token is what keeps other users of the machine or the network, and web pages of other sites
on the same browser, from driving the person, placing instructions, releasing the e-stop or
controlling the simulator. The cookie is HttpOnly and SameSite=Strict, named after the port so two
pages on one host keep their own. A browser always sends a websocket's Origin: another site's page
(including another port of the same host, which shares the host's cookies) is refused; a client
that is not a browser sends none and needs the token all the same.

Under a launcher (``SRS_LAUNCH_ID``) a random token is the launch's: written once to a file only
its user may read, read again by an HMI the launcher restarted after a crash, so the page keeps
its address and the open tabs, reconnecting every second, get back in with their cookie. A clean
stop removes the file.
"""

from __future__ import annotations

import hmac
import logging
import math
import os
import secrets
import tempfile
import time
from pathlib import Path
from urllib.parse import urlsplit

from common.runtime.state_files import state_folder
from services.hmi.params import TOKEN_FORMAT

REFUSAL_LOG_S = 10.0  # a stream of refusals of one kind: one line, then one at most this often with the count


class Access:
    """The page's token (the configured one, or a random one) and how a request shows it."""

    def __init__(self, token: str, port: int):
        self.token = token or new_token()
        self.cookie = f"srs_hmi_{port}"

    def url(self, base: str) -> str:
        return f"{base}?token={self.token}"

    def allows(self, *given: str | None) -> bool:
        """Whether any of the given tokens (from the address, the cookie) is the page's."""
        want = self.token.encode()
        return any(g is not None and hmac.compare_digest(g.encode("utf-8", "replace"), want) for g in given)


def new_token() -> str:
    return secrets.token_urlsafe(24)


def token_path(state_dir: str, human_id: str, launch_id: str) -> Path:
    """``state_dir`` or ``$SRS_STATE_DIR/hmi`` or ``~/.cache/srs-search/hmi``, then ``<human id>-<launch id>.token``."""
    base = state_folder(state_dir, "hmi")
    return base / f"{human_id}-{launch_id}.token"


def kept_token(path: Path) -> str:
    """The token in path, or a new one written there (mode 0600, by a rename: never half a token).
    A file that is not a token is replaced; OSError if the file can be neither read nor written."""
    try:
        token = path.read_text().strip()
        if TOKEN_FORMAT.match(token):
            return token
    except FileNotFoundError:
        pass
    token = new_token()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")  # mode 0600
    try:
        with os.fdopen(fd, "w") as f:
            f.write(token + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return token


def same_origin(origin: str | None, host: str) -> bool:
    """A websocket's Origin header names the page's own host:port (or is absent: no browser opened it)."""
    if origin is None:
        return True
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()


class Refusals:
    """Refused requests counted per kind (``refused_<kind>``), each kind logged once, then at most every
    ``REFUSAL_LOG_S`` with its count, so a flood of refused requests cannot flood the log."""

    def __init__(self, logger: logging.Logger, kinds: tuple[str, ...]):
        self.counts = {f"refused_{kind}": 0 for kind in kinds}
        self._logger = logger
        self._logged_at = {kind: -math.inf for kind in kinds}

    def refuse(self, kind: str, message: str) -> None:
        self.counts[f"refused_{kind}"] += 1
        now = time.monotonic()
        if now - self._logged_at[kind] >= REFUSAL_LOG_S:
            self._logged_at[kind] = now
            self._logger.warning("%s (%d refused so far)", message, self.counts[f"refused_{kind}"])
