"""The web dashboard under `/ui` (see docs/dashboard.md).

Pages are HTML shells that carry no data: the browser fetches everything from the REST
API with the token the user typed (kept in `sessionStorage`, sent as `Authorization:
Bearer`), so the service's rule that every data route needs a token holds for the UI
too. A navigation cannot carry that header, which is why nothing is rendered into
the page on the server beyond ids taken from the URL (autoescaped).
"""

from api.dashboard.routes import router

__all__ = ["router"]
