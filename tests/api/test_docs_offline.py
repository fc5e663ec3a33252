"""/docs (Swagger UI) and /redoc in a real headless Chromium with every request that does not
go to this machine refused: both render every operation from files the API serves itself."""
from __future__ import annotations

import os
import shutil
from urllib.parse import urlsplit

from playwright.sync_api import expect

from harness import REPO

LOCAL = {"127.0.0.1", "localhost"}
RENDERED = 30_000  # ms: parsing and drawing 21 operations takes seconds on a loaded machine


def offline(page) -> list[str]:
    """Refuse every request to another host; the list of those refused."""
    refused: list[str] = []

    def route(r):
        if urlsplit(r.request.url).hostname in LOCAL:
            r.continue_()
        else:
            refused.append(r.request.url)
            r.abort("internetdisconnected")
    page.route("**/*", route)
    return refused


def operations(api) -> list[tuple[str, str]]:
    spec = api.get("/openapi.json").json()
    return [(m.upper(), p) for p, ops in spec["paths"].items() for m in ops]


def test_swagger_ui_renders_every_operation_offline(api, page, logdir):
    refused = offline(page)
    page.goto(f"{api.base_url}/docs")
    ops = operations(api)
    expect(page.locator(".opblock")).to_have_count(len(ops), timeout=RENDERED)
    for method, path in ops:
        expect(page.locator(f".opblock-summary-{method.lower()} [data-path='{path}']")).to_be_visible()
    shot = logdir / "api-docs-offline.png"
    page.screenshot(path=str(shot), full_page=True)
    if os.environ.get("HRC_UPDATE_DOCS") == "1":
        shutil.copyfile(shot, REPO / "docs" / "api-docs-offline.png")
    # an operation opened shows its request body, drawn from its pydantic model
    page.locator(".opblock-summary-post [data-path='/task-properties']").click()
    expect(page.locator(".opblock.is-open .body-param__example")).to_contain_text("pick_white_box")
    assert refused == [], f"the page asked for {refused}"


def test_redoc_renders_every_operation_offline(api, page):
    refused = offline(page)
    page.goto(f"{api.base_url}/redoc")
    ops = operations(api)
    expect(page.locator("[data-section-id*='/operation/']")).to_have_count(len(ops), timeout=RENDERED)
    expect(page.locator("h2", has_text="Create Property")).to_be_visible()
    assert refused == [], f"the page asked for {refused}"
