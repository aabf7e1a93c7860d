from __future__ import annotations

import uuid
from typing import Literal

from pydantic import BaseModel, Field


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


class StationMe(BaseModel):
    """Who the station key belongs to."""

    service: Literal["tremor"] = Field("tremor", description="always 'tremor': the URL is "
                                                             "this service")
    station_id: str = Field(description="the manifests' station_id: every bundle this "
                                        "station uploads must carry it")
    name: str
    site_id: uuid.UUID
    site_name: str
    max_upload_bytes: int = Field(description="the largest archive a (tus) upload may have")
