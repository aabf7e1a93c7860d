"""Authenticate users: constant-ish time for unknown users, rehash on login."""
from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.core.security import verify_password
from app.models import User


def normalise_email(email: str) -> str:
    return email.strip().lower()


def authenticate(db: Session, email: str, password: str) -> User | None:
    """The active user with these credentials, or ``None``.

    An unknown e-mail still verifies a (dummy) Argon2 hash, so the response time
    does not reveal which accounts exist. A hash made with older parameters is
    replaced by a fresh one (flushed with the request's transaction).
    """
    user = db.scalar(select(User).where(func.lower(User.email) == normalise_email(email)))
    ok, new_hash = verify_password(password, user.password_hash if user else None)
    if user is None or not ok or not user.is_active:
        return None
    if new_hash is not None:
        user.password_hash = new_hash
        db.flush()
    return user
