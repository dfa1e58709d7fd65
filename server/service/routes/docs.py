"""``GET /docs``: the OpenAPI page, with Swagger UI served from ``web/node_modules`` (nothing from a CDN).

swagger-ui-dist comes from the npm registry with uPlot (``web/package.json``); without ``npm ci`` in ``web/``
the page says so and links the OpenAPI schema (FastAPI's default page would load Swagger UI from a CDN).
"""
from __future__ import annotations

from html import escape
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

SWAGGER_PREFIX = "/vendor/swagger-ui"


def swagger_router(app: FastAPI, web_dir: Path) -> APIRouter:
    """Mount the local Swagger UI assets (if installed) and return the router of ``/docs``."""
    dist = web_dir / "node_modules" / "swagger-ui-dist"
    local = (dist / "swagger-ui-bundle.js").is_file()
    if local:
        app.mount(SWAGGER_PREFIX, StaticFiles(directory=dist), name="swagger-ui")
    router = APIRouter(tags=["docs"])

    @router.get("/docs", include_in_schema=False)
    def docs(request: Request) -> HTMLResponse:
        openapi_url, title = str(request.app.openapi_url), f"{request.app.title} — API"
        if not local:
            return HTMLResponse(f"<!doctype html><title>{escape(title)}</title><p>Swagger UI is not installed: "
                                f"run <code>npm ci</code> in web/. The schema: <a href=\"{escape(openapi_url)}\">"
                                f"{escape(openapi_url)}</a></p>")
        return get_swagger_ui_html(openapi_url=openapi_url, title=title,
                                   swagger_js_url=f"{SWAGGER_PREFIX}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{SWAGGER_PREFIX}/swagger-ui.css",
                                   swagger_favicon_url=f"{SWAGGER_PREFIX}/favicon-32x32.png")

    return router
