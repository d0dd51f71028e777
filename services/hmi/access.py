"""Who may use the HMI page: its tokens and roles, the websocket's origin, and the refusals' counts and log lines.

Pure (no server, no bus); `services.hmi.server` asks these on every request::

    access = Access(hmi["token"], port, hmi["operator_token"])   # '' : a random token, made now
    access.url("http://127.0.0.1:8080/")     # 'http://127.0.0.1:8080/?token=...' (the person's, printed at start)
    access.url(base, "operator")             # the operator's address (printed at start too)
    access.role(query_token, cookie)         # 'operator', 'person' or None: the token given in the address or the cookie
    access.allows(query_token, cookie)       # any role at all
    allowed(role, "estop", {"latched": False})    # False for the person: releasing an e-stop is the operator's
    same_origin(origin, host)                # a websocket opened by the page itself (or by no browser)
    refusals.refuse("token", "...")          # counted; logged once, then at most every REFUSAL_LOG_S
    kept_token(token_path("", "h1", launch_id))   # under a launcher: the launch's random token, kept in a file

Two roles, each with its own token (so its own address): the **person** drives the avatar, places
and cancels instructions and may latch the e-stop (anyone who sees danger must be able to stop the
robot); the **operator** may do all that and also release a latched e-stop and control the simulator
(start, pause, resume an episode). A request of the person's that is the operator's is refused with
its reason on the page, counted (``refused_role``) and logged. Study mode's own steps (begin, start
the next episode, answer) stay the participant's: its episodes follow the study's plan, not the page's
choice.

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


ROLES = ("operator", "person")  # the strongest first: a request showing both tokens is the operator's
OPERATOR_CONTROL = ("reset", "pause", "resume")  # the simulator's control ops that change the run ('status' reads)


class Access:
    """The page's tokens per role (the configured ones, or random ones) and how a request shows them."""

    def __init__(self, token: str, port: int, operator_token: str = ""):
        self.tokens = {"person": token or new_token(), "operator": operator_token or new_token()}
        if self.tokens["person"] == self.tokens["operator"]:
            raise ValueError("the person's and the operator's page tokens must differ ([hmi] token, operator_token)")
        self.cookie = f"srs_hmi_{port}"

    @property
    def token(self) -> str:
        """The person's token."""
        return self.tokens["person"]

    def url(self, base: str, role: str = "person") -> str:
        return f"{base}?token={self.tokens[role]}"

    def role(self, *given: str | None) -> str | None:
        """The role whose token is among the given ones (from the address, the cookie), or None."""
        for role in ROLES:
            want = self.tokens[role].encode()
            if any(g is not None and hmac.compare_digest(g.encode("utf-8", "replace"), want) for g in given):
                return role
        return None

    def allows(self, *given: str | None) -> bool:
        """Whether any of the given tokens is one of the page's."""
        return self.role(*given) is not None


def allowed(role: str, kind: str, request: dict) -> bool:
    """Whether a websocket request of this kind may come from this role (see the module docstring)."""
    if role == "operator":
        return True
    if kind == "estop":
        return request.get("latched") is True
    if kind == "control":
        return request.get("op") not in OPERATOR_CONTROL
    return True


def new_token() -> str:
    return secrets.token_urlsafe(24)


def token_path(state_dir: str, human_id: str, launch_id: str, role: str = "person") -> Path:
    """``state_dir`` or ``$SRS_STATE_DIR/hmi`` or ``~/.cache/srs-search/hmi``, then ``<human id>-<launch id>.token``
    (the person's) or ``<human id>-<launch id>.<role>.token``."""
    base = state_folder(state_dir, "hmi")
    return base / (f"{human_id}-{launch_id}.token" if role == "person" else f"{human_id}-{launch_id}.{role}.token")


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
