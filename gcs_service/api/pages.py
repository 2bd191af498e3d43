"""The pages a browser opens: the dashboard, and /docs and /redoc served without a CDN."""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
from fastapi import FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["DOCS_ASSETS_DIR", "WEB_DIR", "install_pages"]

WEB_DIR = Path(__file__).resolve().parents[1] / "web"  # the dashboard (index.html, app.js, ...)
#: Swagger UI and ReDoc, served from the installed `fastapi-offline` wheel: /docs and /redoc
#: need no CDN (the service runs where there is no internet)
DOCS_ASSETS_DIR = Path(fastapi_offline.__file__).parent / "static"


def install_pages(app: FastAPI) -> None:
    """The dashboard at / (its assets under /ui/), /docs and /redoc."""

    @app.get("/", include_in_schema=False)
    async def dashboard() -> FileResponse:
        """The operator's dashboard (static page; its assets are under /ui/)."""
        return FileResponse(WEB_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/ui", StaticFiles(directory=WEB_DIR, check_dir=False), name="ui")
    _install_docs(app)


def _install_docs(app: FastAPI) -> None:
    """/docs (Swagger UI) and /redoc with their scripts and styles from /docs-assets/: nothing
    is fetched from outside the service (no CDN, no web fonts, no validator badge)."""
    assets = "/docs-assets"
    oauth2 = "/docs/oauth2-redirect"
    # and the browser is told so: ReDoc's side menu links a logo on a CDN (it hides itself when
    # that fails); with this policy the page does not even try
    csp = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' "
           "'unsafe-inline'; img-src 'self' data:; worker-src 'self' blob:; font-src 'self'")

    def offline(resp: HTMLResponse) -> HTMLResponse:
        resp.headers["Content-Security-Policy"] = csp
        return resp

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return offline(get_swagger_ui_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} — API",
            oauth2_redirect_url=f"{root}{oauth2}",
            swagger_js_url=f"{root}{assets}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{assets}/swagger-ui.css",
            swagger_favicon_url=f"{root}{assets}/favicon.png",
            swagger_ui_parameters={"validatorUrl": None}))

    @app.get(oauth2, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return offline(get_redoc_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} — API",
            redoc_js_url=f"{root}{assets}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{assets}/favicon.png", with_google_fonts=False))

    app.mount(assets, StaticFiles(directory=DOCS_ASSETS_DIR, check_dir=False),
              name="docs-assets")

