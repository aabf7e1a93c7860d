"""``GET /api/v1/stations/me``: the calling station's identity, for its client to check first.

``tremor upload`` and ``tremor station watch`` ask this before they pack or send
anything: it proves that the URL is this service (``service`` is ``"tremor"``), that
the key is a live station key, and names the ``station_id`` every bundle of this
station must carry, its site, and the largest upload the service takes. Users get
403 (their own identity is ``/api/v1/auth/me``).
"""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from app.api.deps import STATION, Principal, SettingsDep, allow
from app.auth.schemas import StationMe
from app.core.errors import PROBLEM_RESPONSES

router = APIRouter(prefix="/stations", tags=["stations"], responses=PROBLEM_RESPONSES)

StationCaller = Annotated[Principal, Depends(allow(STATION))]


@router.get("/me", response_model=StationMe)
def station_me(principal: StationCaller, settings: SettingsDep) -> StationMe:
    """The station's id, name and site (station keys only: users get 403)."""
    station = principal.station
    assert station is not None  # allow(STATION) admits stations only
    return StationMe(station_id=station.station_id, name=station.name, site_id=station.site_id,
                     site_name=station.site.name, max_upload_bytes=settings.max_upload_bytes)
