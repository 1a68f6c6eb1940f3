"""The browser dashboard: ``web/`` served at ``/``, plotly.js from the plotly package, recipes.

* ``GET /`` is ``web/index.html``; ``/static/...`` is the rest of ``web/`` (CSS, ES modules).
* ``GET /static/plotly.min.js`` is the plotly.js bundle shipped inside the installed plotly
  Python package, so the page needs no CDN and works offline.
* ``GET /api/recipes`` lists the built-in recipes for the form's recipe picker.

Every page response carries a Content-Security-Policy limited to the server's own origin, so
the browser itself refuses any request outside it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, status
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles

import server
from server.api.deps import Viewer
from server.model.recipes import RecipeSummary
from server.recipes import Recipe, load_builtin_recipes
from server.scheduling.plan import recipe_spec

#: The dashboard's files: ``HFRR_WEB_DIR`` if set (the container installs the package
#: non-editable and keeps web/ at /app/web), else the repository's web/ beside the package.
WEB_DIR = Path(
    os.environ.get("HFRR_WEB_DIR") or Path(server.__file__).resolve().parent.parent / "web"
)

#: Only the server's own origin: scripts, styles, data and the websocket (``'self'`` covers
#: ws:// on the same host and port). Plotly sets inline styles, hence ``'unsafe-inline'`` for
#: styles only; no inline or foreign script is ever allowed.
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'"
)
PAGE_HEADERS = {
    "Content-Security-Policy": CSP,
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


def plotly_js_path() -> Path | None:
    """The plotly.js bundle inside the installed plotly package, or None when missing."""
    try:
        import plotly
    except ImportError:
        return None
    path = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    return path if path.is_file() else None


class _StaticNoCache(StaticFiles):
    """``web/`` with revalidation on every load, so an updated module is never stale."""

    def file_response(self, *args: Any, **kwargs: Any) -> Response:
        resp = super().file_response(*args, **kwargs)
        resp.headers["Cache-Control"] = "no-cache"
        resp.headers["X-Content-Type-Options"] = "nosniff"
        return resp


#: What the picker sets from a recipe condition: the set points, the bath, the simulated fluid
#: and the friction cut-off (every key, so a condition without a bath clears the last one's).
PICKER_FIELDS = {
    "frequency_hz",
    "amplitude_um",
    "normal_force_n",
    "duration_s",
    "recipe",
    "recipe_condition",
    "fluid",
    "fluid_temperature_c",
    "temperature_band_c",
    "temperature_settle_s",
    "temperature_policy",
}
PICKER_LIMITS = {"friction_mu_limit", "friction_mu_hold_s", "friction_mu_spike"}


def _with_specs(recipe: Recipe) -> RecipeSummary:
    """The recipe's summary, each condition with the spec fields a start of it sets, as the
    queue's :func:`recipe_spec` makes them (the operator's labels are left to the form)."""
    out = RecipeSummary.of(recipe)
    for i, c in enumerate(out.conditions):
        spec = recipe_spec(recipe, i)
        c.spec = spec.model_dump(mode="json", include=PICKER_FIELDS)
        limits = spec.limits.model_dump(mode="json", include=PICKER_LIMITS)
        c.spec.update({f"limits.{k}": v for k, v in limits.items()})
    return out


def include(app: FastAPI) -> None:
    """Mount the dashboard on ``app`` (called by ``server.app.create_app``)."""
    index = WEB_DIR / "index.html"
    plotly_js = plotly_js_path()

    @app.get(
        "/api/recipes",
        tags=["recipes"],
        summary="Built-in recipes (recipe picker)",
        response_model_exclude_none=True,
    )
    async def recipes(_: Viewer) -> list[RecipeSummary]:
        return [_with_specs(r) for r in load_builtin_recipes().values()]

    @app.get("/", include_in_schema=False)
    async def dashboard() -> Response:
        if not index.is_file():
            raise HTTPException(status.HTTP_404_NOT_FOUND, "web/index.html is missing")
        return FileResponse(index, media_type="text/html", headers=PAGE_HEADERS)

    @app.get("/static/plotly.min.js", include_in_schema=False)
    async def plotly_bundle() -> Response:
        if plotly_js is None:
            raise HTTPException(
                status.HTTP_404_NOT_FOUND, "plotly.js not found in the plotly package"
            )
        return FileResponse(
            plotly_js,
            media_type="text/javascript",
            headers={"Cache-Control": "public, max-age=86400", "X-Content-Type-Options": "nosniff"},
        )

    if WEB_DIR.is_dir():
        app.mount("/static", _StaticNoCache(directory=WEB_DIR), name="web")
