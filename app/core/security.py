"""Passwords (Argon2id), user access tokens (JWT, at most 30 minutes), station API keys.

Password checks run at most :data:`MAX_CONCURRENT_HASHES` at a time per process, so a
flood of sign-ins queues for the hasher instead of starving every other request of CPU.

Station keys are 256-bit random strings: a single SHA-256 of such a key cannot be
brute-forced, so it is stored and looked up directly (O(1), unique index) instead of
a slow password hash that would need a scan.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import threading
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, TypeVar

import jwt
from argon2 import Parameters, PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from argon2.profiles import RFC_9106_LOW_MEMORY

#: Station keys start with this prefix, which tells them apart from JWTs in a Bearer header.
STATION_KEY_PREFIX = "tsk_"
T = TypeVar("T")
_TOKEN_TYPE = "access"
#: Tolerated difference between the issuing and the checking clock.
_CLOCK_SKEW = timedelta(minutes=1)

#: The cost of every password hash a deployment makes and checks: RFC 9106's
#: low-memory recommendation (Argon2id, 3 passes over 64 MiB, 4 lanes), the library's
#: default; about 0.13 s per hash on the 2-core test machine.
PRODUCTION_HASH_PARAMETERS: Parameters = RFC_9106_LOW_MEMORY

_hasher = PasswordHasher.from_parameters(PRODUCTION_HASH_PARAMETERS)
#: Verified against when the user does not exist, so that path costs the same time;
#: made at the process's first password check, whoever it is for (not at import: every
#: process start, the CLI's included, would pay a hash).
_dummy_hash: str | None = None


def use_hash_parameters(parameters: Parameters) -> None:
    """Hash (and check unknown users) with ``parameters`` from now on, in this process.

    The test suite's seam (``tests/conftest.py`` sets the cheapest cost, so that a
    sign-in costs microseconds instead of 0.13 s); no deployment calls it. A stored hash
    is always checked with the parameters written in it, and one made with other
    parameters than the current ones is replaced at the next sign-in.
    """
    global _hasher, _dummy_hash
    _hasher, _dummy_hash = PasswordHasher.from_parameters(parameters), None


#: Argon2 computations running at once per process (each uses every core it is given).
MAX_CONCURRENT_HASHES = 1
#: Password checks that may wait for the hasher; beyond them a check is refused at once.
MAX_WAITING_HASHES = 16
#: Niceness of the hashing thread (and of the threads Argon2 starts from it): request
#: threads at the default priority preempt it, so hashing only takes idle CPU.
HASHER_NICENESS = 10


class HasherBusy(Exception):
    """Too many password checks are waiting; the caller should retry later."""


def _lower_priority() -> None:
    # Linux: niceness is per thread, and inherited by the threads it creates; elsewhere,
    # or when not permitted, the hasher runs at the normal priority.
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), HASHER_NICENESS)


class _Hasher:
    """A bounded queue in front of one low-priority hashing thread per process."""

    def __init__(self) -> None:
        self._reset()
        os.register_at_fork(after_in_child=self._reset)

    def _reset(self) -> None:
        self._pool: ThreadPoolExecutor | None = None
        self._slots = threading.BoundedSemaphore(MAX_CONCURRENT_HASHES + MAX_WAITING_HASHES)
        self._lock = threading.Lock()

    def run(self, fn: Callable[..., T], *args: Any) -> T:
        if not self._slots.acquire(blocking=False):
            raise HasherBusy("too many sign-ins at once")
        try:
            with self._lock:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(
                        max_workers=MAX_CONCURRENT_HASHES, thread_name_prefix="argon2",
                        initializer=_lower_priority)
                pool = self._pool
            return pool.submit(fn, *args).result()
        finally:
            self._slots.release()


_HASHER = _Hasher()


def hash_password(password: str) -> str:
    return _HASHER.run(_hasher.hash, password)


def _verify(password: str, password_hash: str | None) -> tuple[bool, str | None]:
    global _dummy_hash
    if _dummy_hash is None:
        _dummy_hash = _hasher.hash(secrets.token_urlsafe(16))
    if password_hash is None:
        with contextlib.suppress(VerificationError):
            _hasher.verify(_dummy_hash, password)
        return False, None
    try:
        _hasher.verify(password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False, None
    return True, (_hasher.hash(password) if _hasher.check_needs_rehash(password_hash) else None)


def verify_password(password: str, password_hash: str | None) -> tuple[bool, str | None]:
    """Check ``password``; return ``(ok, new_hash)``.

    ``new_hash`` is set when the stored hash used older parameters and should be
    replaced. With ``password_hash=None`` (unknown user) a dummy hash is verified so
    that the answer takes the same time as for a wrong password. Raises
    :class:`HasherBusy` when too many checks are already waiting.
    """
    return _HASHER.run(_verify, password, password_hash)


class InvalidToken(Exception):
    """The token is malformed, badly signed, of the wrong type or expired."""


@dataclass(frozen=True)
class TokenClaims:
    user_id: uuid.UUID
    #: The server-side session (``AuthSession.id``) the token belongs to.
    session_id: uuid.UUID
    issued_at: datetime
    expires_at: datetime


def create_access_token(
    user_id: uuid.UUID, *, session_id: uuid.UUID, secret: str, lifetime: timedelta,
    algorithm: str = "HS256", now: datetime | None = None,
) -> str:
    """A signed JWT naming the user and its server-side session; role and site are
    re-read from the database per request."""
    issued = now or datetime.now(UTC)
    payload = {
        "sub": str(user_id),
        "sid": str(session_id),
        "typ": _TOKEN_TYPE,
        "iat": int(issued.timestamp()),
        "exp": int((issued + lifetime).timestamp()),
        "jti": secrets.token_hex(8),
    }
    return jwt.encode(payload, secret, algorithm=algorithm)


def _claim_uuid(payload: dict, name: str) -> uuid.UUID:
    try:
        return uuid.UUID(str(payload[name]))
    except (KeyError, ValueError, TypeError) as exc:
        raise InvalidToken(f"invalid token claim {name!r}") from exc


def decode_access_token(token: str, *, secret: str, max_lifetime: timedelta,
                        algorithm: str = "HS256", now: datetime | None = None) -> TokenClaims:
    """The claims of a valid token, or :class:`InvalidToken`.

    A token is refused once ``max_lifetime`` has passed since it was issued, whatever
    its ``exp`` says, and when it claims to be issued in the future (beyond a minute
    of clock skew).
    """
    try:
        payload = jwt.decode(
            token, secret, algorithms=[algorithm],
            options={"require": ["exp", "sub", "iat", "sid"]},
        )
    except jwt.ExpiredSignatureError as exc:
        raise InvalidToken("token expired") from exc
    except jwt.PyJWTError as exc:
        raise InvalidToken(f"invalid token: {exc}") from exc
    if payload.get("typ") != _TOKEN_TYPE:
        raise InvalidToken("not an access token")
    try:
        issued = datetime.fromtimestamp(payload["iat"], UTC)
        expires = datetime.fromtimestamp(payload["exp"], UTC)
    except (TypeError, ValueError, OverflowError, OSError) as exc:
        raise InvalidToken("invalid token times") from exc
    current = now or datetime.now(UTC)
    if issued > current + _CLOCK_SKEW or current - issued > max_lifetime:
        raise InvalidToken("token expired")
    return TokenClaims(user_id=_claim_uuid(payload, "sub"),
                       session_id=_claim_uuid(payload, "sid"),
                       issued_at=issued, expires_at=expires)


def new_station_key() -> str:
    """A fresh station API key (shown once): prefix + 43 url-safe chars = 256 random bits."""
    return STATION_KEY_PREFIX + secrets.token_urlsafe(32)


def hash_station_key(key: str) -> str:
    """SHA-256 hex of a station key: what the database stores and looks up."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def is_station_key(token: str) -> bool:
    return token.startswith(STATION_KEY_PREFIX)
