"""Decimated live telemetry, published off the real-time loop.

The loop calls :meth:`TelemetryPublisher.offer` every tick. Only one tick in ``every``
gets past a modulo test; that one is appended to an unbounded ``collections.deque`` whose
length the loop itself bounds (append and ``len`` are atomic under the GIL, and only
the loop appends, so the bound is exact and the refusal count is exact). A daemon
thread with its own asyncio loop wakes every ``batch_period``, drains the deque into one
:class:`~hil.mqtt.payloads.TelemetryBatch` and publishes it with aiomqtt (QoS 0).

Nothing the broker does reaches the loop: when the broker is slow the deque fills and
``offer`` refuses (counted); when it is gone the thread keeps draining and discarding
(counted) while it reconnects with exponential backoff, so fresh samples flow as soon as
the broker is back. ``offer`` never raises and never takes a lock.

The thread shares the GIL with the loop: it holds it ~0.2-0.3 ms per publish, at
1/``batch_period`` publishes a second. If that jitter matters, run the loop in its own
process (see docs/mqtt.md).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from typing import Any

import aiomqtt
from paho.mqtt.client import MQTT_ERR_NO_CONN

from hil.mqtt import topics
from hil.mqtt.client import make_client
from hil.mqtt.payloads import (
    PayloadError,
    TelemetryBatch,
    TelemetrySample,
    TelemetryStats,
    sample_from_tuple,
)
from hil.mqtt.settings import MqttSettings

log = logging.getLogger(__name__)


def decimation(tick_period: float, rate_hz: float) -> int:
    """Ticks per offered sample so that offered samples come at about ``rate_hz``."""
    if not tick_period > 0:
        raise ValueError(f"tick_period must be > 0 s, got {tick_period!r}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
    return max(1, round(1.0 / (rate_hz * tick_period)))


class TelemetryPublisher:
    """Loop side: :meth:`offer`. Owner side: :meth:`start`, :meth:`close`, :attr:`stats`.

    With disabled settings (no broker) ``offer`` returns False at once and nothing runs.
    """

    def __init__(
        self,
        settings: MqttSettings,
        run_id: str,
        *,
        tick_period: float = 0.0015,
        rate_hz: float = 50.0,
        every: int | None = None,
        batch_period: float = 0.1,
        buffer: int = 500,
        backoff: tuple[float, float] = (0.1, 2.0),
        max_queued: int = 50,
    ) -> None:
        topics.check_id(run_id, "run_id")
        if every is not None and every < 1:
            raise ValueError(f"every must be >= 1, got {every!r}")
        if not batch_period > 0:
            raise ValueError(f"batch_period must be > 0 s, got {batch_period!r}")
        if buffer < 1:
            raise ValueError(f"buffer must be >= 1 sample, got {buffer!r}")
        if not 0 < backoff[0] <= backoff[1]:
            raise ValueError(f"backoff must be (min, max) with 0 < min <= max, got {backoff!r}")
        self.settings = settings
        self.run_id = run_id
        self.topic = topics.telemetry(run_id)
        self.every = every if every is not None else decimation(tick_period, rate_hz)
        self.batch_period = batch_period
        self.buffer = buffer
        self.backoff = backoff
        self.max_queued = max_queued
        self.enabled = settings.enabled

        self._buf: collections.deque[tuple[Any, ...]] = collections.deque()
        # Each counter has one writer thread: the loop (_offered, _refused) or the
        # publisher (_published, _lost, _batches, _reconnects). Readers see ints.
        self._offered = 0
        self._refused = 0
        self._published = 0
        self._lost = 0
        self._batches = 0
        self._reconnects = 0
        self._seq = 0
        self._invalid_logged = False
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread: threading.Thread | None = None
        self._final_sent = False

    # ---- loop side -------------------------------------------------------------

    def offer(self, tick: int, sample: tuple[Any, ...]) -> bool:
        """Offer one tick's sample (values in ``payloads.TELEMETRY_FIELDS`` order).

        Returns True when the sample was taken. Costs a modulo on most ticks.
        """
        try:
            if tick % self.every or not self.enabled:
                return False
            self._offered += 1
            if len(self._buf) >= self.buffer:
                self._refused += 1
                return False
            self._buf.append(sample)
            return True
        except Exception:  # the loop must never see a telemetry error
            self._refused += 1
            return False

    # ---- owner side ------------------------------------------------------------

    @property
    def dropped(self) -> int:
        return self._refused + self._lost

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    @property
    def stats(self) -> TelemetryStats:
        return TelemetryStats(
            offered=self._offered,
            published=self._published,
            dropped=self.dropped,
            batches=self._batches,
            reconnects=self._reconnects,
        )

    def start(self) -> TelemetryPublisher:
        if not self.enabled or self._thread is not None:
            return self
        self._thread = threading.Thread(
            target=self._thread_main, name=f"telemetry-{self.run_id}", daemon=True
        )
        self._thread.start()
        return self

    def wait_connected(self, timeout: float) -> bool:
        return self._connected.wait(timeout)

    def close(self, timeout: float = 5.0) -> TelemetryStats:
        """Flush what is buffered, publish a ``final`` batch, stop the thread.

        Samples still buffered when the broker is unreachable are counted as dropped.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning(
                    "telemetry %s: publisher thread did not stop in %s s", self.run_id, timeout
                )
            else:
                self._thread = None
        return self.stats

    def __enter__(self) -> TelemetryPublisher:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- publisher thread ------------------------------------------------------

    def _thread_main(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception:
            log.exception("telemetry %s: publisher thread failed", self.run_id)
        finally:
            self._connected.clear()
            self._lost += self._drain_count()

    async def _main(self) -> None:
        delay = self.backoff[0]
        first = True
        while True:
            if not first:
                self._reconnects += 1
            first = False
            try:
                async with make_client(
                    self.settings,
                    f"telemetry-{self.run_id}",
                    max_queued_outgoing_messages=self.max_queued,
                ) as client:
                    self._connected.set()
                    delay = self.backoff[0]
                    log.info(
                        "telemetry %s: connected to %s", self.run_id, self.settings.redacted_url()
                    )
                    while True:
                        stopping = self._stop.is_set()
                        await self._flush(client, final=stopping)
                        if stopping:
                            return
                        await asyncio.sleep(self.batch_period)
            except aiomqtt.MqttError as e:
                log.warning(
                    "telemetry %s: broker unavailable (%s); retry in %.2f s", self.run_id, e, delay
                )
            finally:
                self._connected.clear()
            if self._stop.is_set():
                return
            # Away from the broker: keep the loop's buffer empty so offers are taken
            # (and counted lost here) and the newest samples go out on reconnect.
            end = time.monotonic() + delay
            while not self._stop.is_set() and (left := end - time.monotonic()) > 0:
                self._lost += self._drain_count()
                await asyncio.sleep(min(self.batch_period, left))
            delay = min(delay * 2, self.backoff[1])

    def _drain_count(self) -> int:
        n = 0
        while True:
            try:
                self._buf.popleft()
            except IndexError:
                return n
            n += 1

    def _take_samples(self) -> list[TelemetrySample]:
        samples: list[TelemetrySample] = []
        while True:
            try:
                row = self._buf.popleft()
            except IndexError:
                return samples
            try:
                samples.append(sample_from_tuple(row))
            except PayloadError as e:
                self._lost += 1
                if not self._invalid_logged:
                    self._invalid_logged = True
                    log.error("telemetry %s: dropping invalid samples: %s", self.run_id, e)

    async def _flush(self, client: aiomqtt.Client, *, final: bool) -> None:
        samples = self._take_samples()
        if not samples and not final:
            return
        n = len(samples)
        stats = TelemetryStats(
            offered=self._offered,
            published=self._published + n,
            dropped=self.dropped,
            batches=self._batches + 1,
            reconnects=self._reconnects,
        )
        batch = TelemetryBatch(
            run_id=self.run_id,
            seq=self._seq,
            every=self.every,
            samples=samples,
            stats=stats,
            final=final,
        )
        self._seq += 1
        try:
            await client.publish(
                self.topic, batch.to_json(), qos=0, timeout=max(1.0, 10 * self.batch_period)
            )
        except aiomqtt.MqttCodeError as e:
            # Queue full (slow broker) or no connection: this batch is lost. The latter
            # also ends the connection, which the caller notices on its next await.
            self._lost += n
            if e.rc == MQTT_ERR_NO_CONN:
                raise
            return
        except aiomqtt.MqttError:
            self._lost += n
            raise
        self._published += n
        self._batches += 1
        if final:
            self._final_sent = True
