"""Sign-in redirects and sign-out in Debian's Chromium against a real server."""
from __future__ import annotations

import httpx
import pytest

from tests.dashboard.conftest import CLINICIAN_A, PASSWORD, screenshot

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _sign_in(page, base: str, query: str) -> None:
    page.goto(f"{base}/?{query}")
    page.fill("#username", CLINICIAN_A)
    page.fill("#password", PASSWORD)
    page.press("#password", "Enter")


@pytest.mark.parametrize("next_value", [
    "/%5Cevil.example/x", "//evil.example/x", "https://evil.example/x", "/%2F%2Fevil.example",
    "%2F%5Cevil.example", "javascript:alert(1)", "/\t/evil.example",
])
def test_sign_in_never_leaves_the_site(page, live_server, traffic, next_value: str) -> None:
    base = live_server.base_url
    _sign_in(page, base, f"next={next_value}")
    page.wait_for_url(f"{base}/**")
    page.wait_for_load_state("load")
    assert page.url.startswith(base + "/"), page.url
    assert not traffic.foreign, traffic.foreign


def test_sign_in_follows_a_path_of_the_site(page, live_server) -> None:
    base = live_server.base_url
    target = f"/patients/{live_server.patient_id}"
    _sign_in(page, base, f"next={target}")
    page.wait_for_url(f"{base}{target}")


def test_sign_out_ends_the_token_on_the_server(page, live_server) -> None:
    base = live_server.base_url
    _sign_in(page, base, "")
    page.wait_for_url(f"{base}/patients*")
    token = page.evaluate("sessionStorage.getItem('tremor.token')")
    me = httpx.get(f"{base}/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert me.status_code == 200
    page.click("#logout")
    page.wait_for_url(f"{base}/?*reason=signed-out*")
    assert page.evaluate("sessionStorage.getItem('tremor.token')") is None
    me = httpx.get(f"{base}/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert me.status_code == 401
    screenshot(page, "signed-out")


def test_a_slow_login_page_after_sign_out_is_still_reached_with_its_reason(
        page, live_server) -> None:
    """The page leaves once: while the login page loads (held here for 2.5 s, longer than
    the 1 s renewal check, which finds no token any more), no second navigation to
    "expired" may abort the first."""
    import time

    base = live_server.base_url
    _sign_in(page, base, "")
    page.wait_for_url(f"{base}/patients*")
    page.wait_for_load_state("load")

    def hold(route) -> None:
        time.sleep(2.5)
        route.continue_()

    page.route("**/?*reason=*", hold)
    navigations: list[str] = []
    page.on("framenavigated", lambda frame: navigations.append(frame.url))
    page.click("#logout")
    page.wait_for_url(f"{base}/?*reason=signed-out*", timeout=15_000)
    page.wait_for_load_state("load")
    page.wait_for_timeout(1500)
    assert "reason=signed-out" in page.url, navigations
    assert not any("reason=expired" in url for url in navigations), navigations
