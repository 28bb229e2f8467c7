"""The agent loop: hello, claim, execute in a child process while renewing, upload.

The run executes in a child process (spawned, not forked: the agent has HTTP threads)
so that the agent can stop it on cancel or timeout without trusting the loop to
cooperate, and so that a crash of the run (a segfault in a native back-end) is an
`error` result rather than a lost agent. The child dies with the agent
(PR_SET_PDEATHSIG): after a kill -9 no orphan keeps a rig's port open.
"""

from __future__ import annotations

import ctypes
import json
import logging
import mimetypes
import multiprocessing as mp
import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.agent.client import ServiceClient, ServiceError
from hil.mqtt.settings import MqttSettings

log = logging.getLogger("hil.agent")

PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Ask Linux to signal this process when its parent dies (no-op elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)
    except (OSError, AttributeError):
        pass


@dataclass
class AgentSettings:
    url: str
    token: str
    rig: str
    poll_s: float = 1.0
    work_dir: Path = field(default_factory=lambda: Path(tempfile.gettempdir()) / "hil-agent")
    keep_work: bool = False
    agent_id: str = field(default_factory=lambda: f"{socket.gethostname()}:{os.getpid()}")
    # Broker for presence, wake-ups and live telemetry; disabled: REST polling only.
    mqtt: MqttSettings = field(default_factory=MqttSettings.disabled)
    telemetry_hz: float = 50.0


def _record_for(
    job: dict[str, Any], *, error: str | None = None, aborted: str | None = None
) -> dict[str, Any]:
    """A RunRecord for a run that gave no verdict of its own (error or abort)."""
    from hil.campaign.expand import RunSpec
    from hil.criteria import RunContext, evaluate
    from hil.report import RunRecord
    from hil.scenario import Scenario

    scen = Scenario.model_validate(job["scenario"])
    ctx = RunContext(backend=job["backend"], mode=job["mode"], error=error, aborted=aborted)
    spec = RunSpec(0, job["case"], scen, scen.controller.name, scen.seed, {})
    rec = RunRecord(
        run_id=spec.run_id,
        scenario=scen.name,
        controller=spec.controller,
        backend=job["backend"],
        mode=job["mode"],
        seed=scen.seed,
        verdict=evaluate(scen.criteria, {}, ctx),
    )
    return rec.model_dump(mode="json")


def _execute(
    job: dict[str, Any], out_dir: str, result_path: str, progress: Any, ring: Any = None
) -> None:
    """Child process body: run the scenario, write the RunRecord as JSON. Never raises.

    `ring`: a `hil.mqtt.ring.TelemetryRing` the loops offer live samples into (the
    agent's process publishes them), or None.
    """
    die_with_parent(signal.SIGKILL)
    import traceback

    if ring is not None:
        from hil.mqtt.ring import install

        install(ring)

    try:
        from hil.runner import run_scenario
        from hil.scenario import Scenario

        scen = Scenario.model_validate(job["scenario"])

        def on_progress(done: int, total: int) -> None:
            progress.value = done / total if total else 0.0

        rec = run_scenario(
            scen,
            backend=job["backend"],
            mode=job["mode"],
            port=job.get("port"),
            out_dir=Path(out_dir),
            progress=on_progress,
            rig_options=job.get("options") or None,
        )
        data = rec.model_dump(mode="json")
    except Exception as e:  # the run broke: an `error` result, with the traceback kept
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "error.txt").write_text(traceback.format_exc(), encoding="utf-8")
        data = _record_for(job, error=f"{type(e).__name__}: {e}")
    tmp = result_path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f)
    os.replace(tmp, result_path)


class LeaseLostError(Exception):
    """The service no longer considers this agent the run's holder."""


class Agent:
    """One agent serves one rig: claims and runs one run at a time."""

    def __init__(self, settings: AgentSettings, client: ServiceClient | None = None) -> None:
        self.s = settings
        self.client = client or ServiceClient(settings.url, settings.token)
        self.stop = threading.Event()
        self.wake = threading.Event()  # set by an MQTT wake message
        self.claims = 0  # claim requests made
        self.woken_claims = 0  # of which right after a wake message (not the poll timer)
        self._ctx = mp.get_context("spawn")
        from hil.agent.mqtt import AgentLink

        self.link = AgentLink(settings.mqtt, settings.rig, self.wake)

    def run_forever(self) -> None:
        # Hello first: it interrupts what an earlier agent of this rig left running,
        # before presence says `online` for this one.
        self.client.hello(self.s.rig, self.s.agent_id, {"pid": os.getpid()})
        self.link.start()
        log.info(
            "agent %s serving rig %s at %s (mqtt %s)",
            self.s.agent_id,
            self.s.rig,
            self.s.url,
            self.s.mqtt.redacted_url(),
        )
        woken = False
        try:
            while not self.stop.is_set():
                try:
                    self.wake.clear()
                    self.claims += 1
                    self.woken_claims += woken
                    if woken:
                        log.info("claiming after a wake message")
                    worked = self.run_once()
                    woken = False if worked else self._idle(self.s.poll_s)
                except ServiceError as e:
                    log.warning("service refused: %s", e)
                    woken = self._idle(self.s.poll_s)
        finally:
            self.link.close()

    def _idle(self, seconds: float) -> bool:
        """Wait for the poll interval, a wake message or stop; True when woken."""
        deadline = time.monotonic() + seconds
        while not self.stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            # Short slices so a stop request is seen even without a wake.
            if self.wake.wait(min(left, 0.25)):
                return True
        return False

    def run_once(self) -> bool:
        """Claim and execute one run; False when there was nothing to claim."""
        job = self.client.claim(self.s.rig, self.s.agent_id)
        if job is None:
            return False
        run_id, attempt = int(job["run_id"]), int(job["attempt"])
        log.info("run %s attempt %s: %s", run_id, attempt, job["case"])
        work = self.s.work_dir / f"run{run_id}-{attempt}"
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        self.link.set_busy(str(run_id))
        try:
            return self._run_claimed(job, work, run_id, attempt)
        finally:
            self.link.set_online()

    def _run_claimed(self, job: dict[str, Any], work: Path, run_id: int, attempt: int) -> bool:
        ring = relay = None
        if self.s.mqtt.enabled:
            from hil.agent.mqtt import TelemetryRelay
            from hil.mqtt.ring import TelemetryRing

            ring = TelemetryRing(rate_hz=self.s.telemetry_hz)
            relay = TelemetryRelay(self.s.mqtt, str(run_id), ring).start()
        try:
            record = self._execute_leased(job, work, ring)
        except LeaseLostError as e:
            log.warning("run %s attempt %s: lease lost (%s); result dropped", run_id, attempt, e)
            return True
        finally:
            tele = relay.close() if relay is not None else None
        if tele is not None:
            _note_telemetry(record, tele)
        try:
            self._upload(run_id, attempt, work / "out", record)
        except ServiceError as e:
            if e.status != 409:
                raise
            log.warning("run %s attempt %s: upload refused (%s)", run_id, attempt, e.detail)
        if not self.s.keep_work:
            shutil.rmtree(work, ignore_errors=True)
        return True

    def _execute_leased(self, job: dict[str, Any], work: Path, ring: Any = None) -> dict[str, Any]:
        run_id, attempt = int(job["run_id"]), int(job["attempt"])
        lease_s = float(job["lease_s"])
        every = max(min(lease_s / 3.0, 5.0), 0.05)
        result_path = work / "record.json"
        progress = self._ctx.Value("d", 0.0)
        proc = self._ctx.Process(
            target=_execute,
            args=(job, str(work / "out"), str(result_path), progress, ring),
            daemon=True,
        )
        proc.start()
        started = time.monotonic()
        lease_until = started + lease_s
        stop_reason: str | None = None
        try:
            while proc.is_alive():
                proc.join(every)
                if not proc.is_alive():
                    break
                if time.monotonic() - started > float(job["timeout_s"]):
                    stop_reason = f"timeout: over {float(job['timeout_s']):g} s"
                    break
                try:
                    ans = self.client.renew(
                        run_id,
                        attempt,
                        progress.value,
                        retry_for_s=max(lease_until - time.monotonic() - 0.1, 0.0),
                    )
                except ServiceError as e:
                    if e.status in (404, 409):
                        raise LeaseLostError(str(e.detail)) from None
                    raise
                except Exception as e:  # service unreachable past the lease: it is gone
                    if time.monotonic() >= lease_until:
                        raise LeaseLostError(f"could not renew: {e}") from None
                    continue
                lease_until = time.monotonic() + lease_s
                if ans.get("cancel"):
                    stop_reason = ans.get("reason") or "cancelled"
                    break
                if self.stop.is_set():
                    stop_reason = "agent stopping"
                    break
        finally:
            if proc.is_alive():
                proc.terminate()
                proc.join(5)
                if proc.is_alive():
                    proc.kill()
                    proc.join()
        if stop_reason is not None:
            if stop_reason.startswith("timeout"):
                return _record_for(job, error=stop_reason)
            return _record_for(job, aborted=stop_reason)
        if not result_path.exists():
            return _record_for(job, error=f"run process died (exit code {proc.exitcode})")
        return json.loads(result_path.read_text(encoding="utf-8"))

    def _upload(self, run_id: int, attempt: int, out: Path, record: dict[str, Any]) -> None:
        """Artifacts first, then the result (which closes the attempt). Both idempotent."""
        names: dict[str, Path] = {}
        plots = []
        plot_files = {Path(p).resolve() for p in record.get("plots") or []}
        for p in sorted(plot_files):
            if p.is_file():
                names[f"plots/{p.name}"] = p
                plots.append(f"plots/{p.name}")
        record["plots"] = plots
        trace_dir = record.get("trace_dir")
        if trace_dir and Path(trace_dir).is_dir():
            for p in sorted(Path(trace_dir).rglob("*")):
                if p.is_file() and p.resolve() not in plot_files:
                    names["trace/" + p.relative_to(trace_dir).as_posix()] = p
            record["trace_dir"] = "trace"
        else:
            record["trace_dir"] = None
        if (out / "error.txt").is_file():
            names["error.txt"] = out / "error.txt"
        for name, p in names.items():
            ctype = mimetypes.guess_type(p.name)[0] or "application/octet-stream"
            self.client.upload_artifact(run_id, attempt, name, p.read_bytes(), ctype)
        self.client.upload_result(run_id, attempt, record)


def _note_telemetry(record: dict[str, Any], tele: dict[str, Any]) -> None:
    """Put the live view's accounting (drops) into the run's trace meta (`run.json`)."""
    from hil.trace import META_FILE

    trace_dir = record.get("trace_dir")
    if not trace_dir:
        return
    meta_path = Path(trace_dir) / META_FILE
    if not meta_path.is_file():
        return
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        meta["telemetry"] = tele
        meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    except (OSError, ValueError) as e:
        log.warning("could not note telemetry stats in %s: %s", meta_path, e)
