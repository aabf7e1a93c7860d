from __future__ import annotations

import uuid
from typing import Literal

from pydantic import BaseModel


class Token(BaseModel):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    #: Seconds until the token expires (at most 1800).
    expires_in: int


class Me(BaseModel):
    actor_type: Literal["user", "station"]
    id: uuid.UUID
    role: str
    site_id: uuid.UUID
    site_name: str
    name: str
