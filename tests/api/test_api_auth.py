"""The auth matrix on EVERY write route of the app, and reads needing a token."""

from __future__ import annotations

import re

from api_helpers import Service

# (method, path) -> required role. Compared with the app's own routes below, so a new
# write route fails this file until its role is stated here.
WRITE_ROUTES: dict[tuple[str, str], str] = {
    ("POST", "/rigs"): "admin",
    ("PATCH", "/rigs/{name}"): "admin",
    ("DELETE", "/rigs/{name}"): "admin",
    ("PUT", "/scenarios/{name}"): "operator",
    ("DELETE", "/scenarios/{name}"): "operator",
    ("PUT", "/campaign-definitions/{name}"): "operator",
    ("DELETE", "/campaign-definitions/{name}"): "operator",
    ("POST", "/campaigns"): "operator",
    ("POST", "/campaigns/{campaign_id}/cancel"): "operator",
    ("POST", "/runs/{run_id}/cancel"): "operator",
    ("POST", "/agents/{rig}/hello"): "agent",
    ("POST", "/agents/{rig}/claim"): "agent",
    ("POST", "/runs/{run_id}/lease"): "agent",
    ("PUT", "/runs/{run_id}/attempts/{attempt}/artifacts/{name}"): "agent",
    ("PUT", "/runs/{run_id}/attempts/{attempt}/result"): "agent",
    ("POST", "/schedules"): "admin",
    ("PATCH", "/schedules/{schedule_id}"): "admin",
    ("DELETE", "/schedules/{schedule_id}"): "admin",
    ("POST", "/baselines"): "admin",
    ("DELETE", "/baselines/{baseline_id}"): "admin",
    ("POST", "/tokens"): "admin",
    ("DELETE", "/tokens/{token_id}"): "admin",
}
GRANTED = {
    "viewer": {"viewer", "operator", "admin", "agent"},
    "operator": {"operator", "admin"},
    "admin": {"admin"},
    "agent": {"agent", "admin"},
}
PUBLIC_READS = {"/health", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"}


def _operations(svc: Service) -> list[tuple[str, str]]:
    ops = []
    for path, item in svc.app.openapi()["paths"].items():
        for method in item:
            ops.append((method.upper(), path))
    return ops


def _concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", lambda m: "x" if m.group(0) in ("{name}", "{rig}") else "1", path)


def test_every_write_route_has_a_stated_role(svc: Service) -> None:
    writes = {op for op in _operations(svc) if op[0] in ("POST", "PUT", "PATCH", "DELETE")}
    listed = set(WRITE_ROUTES)
    assert writes == listed, f"unlisted: {sorted(writes - listed)}; gone: {sorted(listed - writes)}"


def test_auth_matrix_on_every_write_route(svc: Service) -> None:
    wrong = []
    for (method, path), need in WRITE_ROUTES.items():
        url = _concrete(path)
        for label, headers in (
            ("no token", {}),
            ("bad token", {"Authorization": "Bearer hil_not-a-token"}),
            ("not bearer", {"Authorization": f"Basic {svc.tokens['admin']}"}),
        ):
            r = svc.client.request(method, url, json={}, headers=headers)
            if r.status_code != 401:
                wrong.append(f"{method} {path} {label}: {r.status_code} (want 401)")
        for role in ("viewer", "operator", "admin", "agent"):
            r = svc.client.request(method, url, json={}, headers=svc.h(role))
            if role in GRANTED[need]:
                if r.status_code in (401, 403):
                    wrong.append(f"{method} {path} as {role}: {r.status_code} (allowed)")
            elif r.status_code != 403:
                wrong.append(f"{method} {path} as {role}: {r.status_code} (want 403)")
    assert not wrong, "\n".join(wrong)


def test_reads_need_a_token_and_any_role_reads(svc: Service) -> None:
    wrong = []
    for method, path in _operations(svc):
        if method != "GET" or path in PUBLIC_READS:
            continue
        url = _concrete(path)
        if svc.client.get(url).status_code != 401:
            wrong.append(f"GET {path} without token")
        for role in ("viewer", "agent"):
            if svc.client.get(url, headers=svc.h(role)).status_code in (401, 403) and not (
                path.startswith("/tokens")
            ):
                wrong.append(f"GET {path} as {role}")
        if (
            path.startswith("/tokens")
            and svc.client.get(url, headers=svc.h("operator")).status_code != 403
        ):
            wrong.append(f"GET {path} as operator (tokens are admin-only)")
    assert not wrong, "\n".join(wrong)
    assert svc.client.get("/health").status_code == 200


def test_revoked_token_is_refused(svc: Service) -> None:
    r = svc.client.post("/tokens", json={"name": "temp", "role": "viewer"}, headers=svc.h("admin"))
    assert r.status_code == 201
    tok, tid = r.json()["token"], r.json()["id"]
    listed = svc.client.get("/tokens", headers=svc.h("admin")).json()["items"]
    assert all("token" not in t for t in listed)  # never shown again
    assert svc.client.get("/rigs", headers={"Authorization": f"Bearer {tok}"}).status_code == 200
    svc.client.delete(f"/tokens/{tid}", headers=svc.h("admin"))
    assert svc.client.get("/rigs", headers={"Authorization": f"Bearer {tok}"}).status_code == 401


def test_tokens_are_stored_hashed(svc: Service) -> None:
    from sqlalchemy import select

    from api import db
    from api.auth import hash_token
    from api.models import ApiToken

    with db.transaction(svc.app.state.sessions) as s:
        hashes = set(s.scalars(select(ApiToken.token_hash)))
    for tok in svc.tokens.values():
        assert tok not in hashes and hash_token(tok) in hashes
