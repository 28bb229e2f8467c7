"""The service's REST API as the agent uses it, with retries across service restarts."""

from __future__ import annotations

import time
from typing import Any

import httpx


class ServiceError(RuntimeError):
    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail


class ServiceClient:
    """Thin client; transport errors and 5xx are retried for `retry_for_s` seconds.

    Every call the agent retries is idempotent on the service side (claims are guarded
    by the one-run-per-rig rule, results and artifacts are keyed by run + attempt).
    """

    def __init__(
        self,
        base_url: str,
        token: str,
        *,
        retry_for_s: float = 120.0,
        timeout_s: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.retry_for_s = retry_for_s
        self.http = httpx.Client(
            base_url=base_url.rstrip("/"),
            headers={"Authorization": f"Bearer {token}"},
            timeout=timeout_s,
            transport=transport,
        )

    def close(self) -> None:
        self.http.close()

    def request(
        self, method: str, url: str, *, retry_for_s: float | None = None, **kw: Any
    ) -> httpx.Response:
        deadline = time.monotonic() + (self.retry_for_s if retry_for_s is None else retry_for_s)
        delay = 0.2
        while True:
            try:
                r = self.http.request(method, url, **kw)
                if r.status_code < 500:
                    return r
                err: Exception = ServiceError(r.status_code, r.text)
            except httpx.TransportError as e:
                err = e
            if time.monotonic() + delay > deadline:
                raise err
            time.sleep(delay)
            delay = min(delay * 2, 5.0)

    def _json(self, r: httpx.Response) -> Any:
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail")
            except ValueError:
                detail = r.text
            raise ServiceError(r.status_code, detail)
        return r.json() if r.content else None

    def hello(self, rig: str, agent: str, info: dict[str, Any]) -> Any:
        return self._json(
            self.request("POST", f"/agents/{rig}/hello", json={"agent": agent, "info": info})
        )

    def claim(self, rig: str, agent: str) -> dict[str, Any] | None:
        r = self.request("POST", f"/agents/{rig}/claim", json={"agent": agent})
        if r.status_code == 204:
            return None
        return self._json(r)

    def renew(
        self, run_id: int, attempt: int, progress: float | None, retry_for_s: float
    ) -> dict[str, Any]:
        body: dict[str, Any] = {"attempt": attempt}
        if progress is not None:
            body["progress"] = min(max(progress, 0.0), 1.0)
        r = self.request("POST", f"/runs/{run_id}/lease", json=body, retry_for_s=retry_for_s)
        return self._json(r)

    def upload_artifact(
        self, run_id: int, attempt: int, name: str, data: bytes, content_type: str
    ) -> Any:
        r = self.request(
            "PUT",
            f"/runs/{run_id}/attempts/{attempt}/artifacts/{name}",
            content=data,
            headers={"Content-Type": content_type},
        )
        return self._json(r)

    def upload_result(self, run_id: int, attempt: int, record: dict[str, Any]) -> Any:
        r = self.request(
            "PUT", f"/runs/{run_id}/attempts/{attempt}/result", json={"record": record}
        )
        return self._json(r)
