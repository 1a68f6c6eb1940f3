"""The page a person gets instead of a JSON 401 (a bad, revoked or expired token or session).

Which caller gets it is decided by the ``Accept`` header: a ``GET`` whose ``Accept`` lists
``text/html`` (a browser opening ``/login?token=...``, the report link, ``/lab`` with a
revoked cookie) gets this page, with status 401 still; everything else (the dashboard's
``fetch`` calls send ``Accept: application/json``, API clients ``*/*`` or nothing) keeps the
JSON ``{"detail": ...}`` answer.

The page logs in without a script: its form sends the token to ``GET /login``, which sets
the session cookie and goes to the dashboard, exactly like the URL the server prints.
"""

from __future__ import annotations

from collections.abc import Mapping
from html import escape

from fastapi import Request
from fastapi.responses import HTMLResponse

from server.api.web import PAGE_HEADERS

_PAGE = """<!doctype html>
<html lang="en">
<head>
  <meta charset="utf-8">
  <meta name="viewport" content="width=device-width, initial-scale=1">
  <title>Log in - HFRR Dashboard</title>
  <link rel="icon" href="data:,">
  <style>
    body {{ font: 16px/1.5 system-ui, sans-serif; margin: 0; background: #f4f5f7; color: #1d2330; }}
    main {{ max-width: 30rem; margin: 12vh auto; background: #fff; padding: 2rem;
           border-radius: 8px; box-shadow: 0 2px 10px rgba(0,0,0,.08); }}
    h1 {{ font-size: 1.4rem; margin: 0 0 .75rem; }}
    .why {{ color: #8a1c1c; }}
    label {{ display: block; margin: 1rem 0 .25rem; font-weight: 600; }}
    input {{ width: 100%; box-sizing: border-box; padding: .5rem; font-size: 1rem; }}
    button {{ margin-top: 1rem; padding: .5rem 1.25rem; font-size: 1rem; }}
    .muted {{ color: #5b6475; font-size: .9rem; }}
  </style>
</head>
<body>
  <main>
    <h1>HFRR Dashboard: log in</h1>
    <p id="login-why" class="why">{why}</p>
    <form id="login-page-form" method="get" action="/login" autocomplete="off">
      <label for="login-page-token">Your access token</label>
      <input id="login-page-token" name="token" type="password" required maxlength="200">
      <button id="login-page-button" type="submit">Log in</button>
    </form>
    <p class="muted">The token is the one you were given for this rig (the server prints the
    operator's login address when it starts). If yours stopped working, ask the person who
    manages the rig's users for a new one.</p>
    <p><a id="login-page-dashboard" href="/">Go to the dashboard</a></p>
  </main>
</body>
</html>
"""


def wants_page(request: Request) -> bool:
    """A browser navigating (GET, ``Accept`` lists ``text/html``), not a script or client."""
    accept = request.headers.get("accept", "")
    return request.method == "GET" and "text/html" in accept.lower()


def why(request: Request) -> str:
    """The reason in plain words: a bad login link, or a session that is missing or over."""
    if request.url.path == "/login":
        return "That token is not known here, or it has been revoked. Enter a valid one."
    return (
        "You are not logged in, or your session has ended (you logged out, or the token "
        "was revoked or has expired). Log in to see this page."
    )


def login_page(request: Request, headers: Mapping[str, str] | None = None) -> HTMLResponse:
    """The 401 page for ``request``."""
    return HTMLResponse(
        _PAGE.format(why=escape(why(request))),
        status_code=401,
        headers={**PAGE_HEADERS, **(headers or {})},
    )
