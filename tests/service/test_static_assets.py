"""Versioned static files are immutable; pages are no-cache with an entity tag (304)."""
from __future__ import annotations

import re

from fastapi.testclient import TestClient

from app.dashboard.assets import assets_of
from app.dashboard.pages import FRONTEND_DIR, IMMUTABLE


def test_pages_name_versioned_files_served_as_immutable(client: TestClient) -> None:
    page = client.get("/patients")
    assert page.status_code == 200 and page.headers["cache-control"] == "no-cache"
    etag = page.headers["etag"]
    urls = re.findall(r'(?:src|href)="(/static/[^"]+)"', page.text)
    own = [u for u in urls if "/vendor/" not in u]
    assert own and all(re.search(r"\.[0-9a-f]{12}\.(js|css)$", u) for u in own), urls
    for url in own:
        r = client.get(url, headers={"Accept-Encoding": "gzip"})
        assert r.status_code == 200 and r.headers["cache-control"] == IMMUTABLE
        assert r.headers["content-encoding"] == "gzip"
        plain = client.get(url, headers={"Accept-Encoding": "identity"})
        assert "content-encoding" not in plain.headers and plain.content == r.content
    module = client.get(own[-1]).text
    assert re.search(r'from "\./api\.[0-9a-f]{12}\.js"', module), module[:200]

    again = client.get("/patients", headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.content == b""
    assert again.headers["etag"] == etag
    other = client.get("/patients", headers={"If-None-Match": '"stale"'})
    assert other.status_code == 200 and other.content == page.content


def test_plain_names_stay_served_and_revalidated(client: TestClient) -> None:
    r = client.get("/static/js/api.js")
    assert r.status_code == 200 and r.headers["cache-control"] == "no-cache"
    versioned = assets_of(FRONTEND_DIR).names["js/api.js"]
    assert client.get("/static/" + versioned.replace(".js", "0.js")).status_code == 404
