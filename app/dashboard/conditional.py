"""Entity tags: a page or a JSON view answered 304 when the browser has it already."""
from __future__ import annotations

import hashlib
from typing import Any

from fastapi import Request, status
from fastapi.responses import Response
from pydantic import BaseModel

from app.audit.service import AuditedAccess


def etag_matches(request: Request, etag: str) -> bool:
    """Whether the request's ``If-None-Match`` names ``etag`` (or ``*``)."""
    given = request.headers.get("if-none-match")
    if not given:
        return False
    tags = {t.strip().removeprefix("W/") for t in given.split(",")}
    return "*" in tags or etag in tags


#: ``responses=`` of a route answered by :func:`conditional_json`.
NOT_MODIFIED: dict[int | str, dict[str, Any]] = {304: {
    "description": "Not modified: If-None-Match names the view's current ETag (no body)",
    "headers": {"ETag": {"description": "the view's entity tag", "schema": {"type": "string"}}}}}


def conditional_json(request: Request, access: AuditedAccess, view: BaseModel,
                     **audit: Any) -> Response:
    """``view`` as JSON with an entity tag (a hash of the body), audited as served.

    A request whose ``If-None-Match`` names the tag of the view it would get is answered
    304 without a body and without an audit event: nothing is disclosed that the caller
    was not served (and audited) before. Scope and role are checked as for any request,
    and a refusal is still recorded.
    """
    body = view.model_dump_json().encode("utf-8")
    etag = '"' + hashlib.sha256(body).hexdigest()[:32] + '"'
    if etag_matches(request, etag):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers={"ETag": etag})
    access.allowed(**audit)
    return Response(body, media_type="application/json", headers={"ETag": etag})
