"""The station service: its bays, the link to the dashboard, the local queue, recovery and shutdown.

Work comes from three places: commands in the dashboard's answers (the operator's screen, the API, the
line's batch queue), and the station's own queue (a CSV file, or the demo's endless feeder). Every plate
runs through `BayController`, so all of them are recorded the same way."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
import time
from typing import cast

from station import __version__
from station.recipes.compiler import compile_recipe
from station.recipes.predict import predict
from station.recording.retention import RetentionPolicy, apply_retention, disk_use
from station.runs import BayEndpoints
from station.service.bay import BayBusy, BayController, ServiceContext
from station.service.config import StationConfig
from station.service.fixture_gate import FixtureGate
from station.service.journal import Journal, interrupted_records, restore_units
from station.service.link import HttpLink, LinkError
from station.service.queue import LocalQueue

log = logging.getLogger(__name__)


class StationService:
    HEADS_INTERVAL_S = 3600.0
    def __init__(self, cfg: StationConfig, writer=None, sim_factory=None) -> None:
        self.cfg = cfg
        self.name = cfg.station.name
        self.writer = writer
        self.sim_factory = sim_factory  # async (bay name, SimBayConfig, speed) -> a started SimBay
        self.bays: dict[str, BayController] = {}
        self.sims: list = []
        self.link: HttpLink | None = None
        self.queue = LocalQueue(cfg.queue.file, cfg.queue.generate, cfg.queue.generate_prefix, self.name)
        self.acks: list[dict] = []
        self.ctx: ServiceContext | None = None  # set by start()
        self._disk: tuple[float, dict] | None = None  # (when, the recordings' disk use)
        self.finished: list[dict] = []  # units whose plate ended, until a report carrying them is answered
        self._changed = asyncio.Event()
        self._stopping = asyncio.Event()
        self._retention_wake = asyncio.Event()  # set at shutdown: the retention loop's long wait ends
        self._tasks: list[asyncio.Task] = []
        self._closing = False  # no new work
        self._loops_stop = False  # the cycles are over: the report and feed loops end
        self.reports_sent = 0

    # ---- life cycle ------------------------------------------------------------------------------------
    async def start(self) -> StationService:
        st = self.cfg.station
        plan, warnings = compile_recipe(st.recipe)
        for w in warnings:
            log.warning("recipe: %s", w)
        if self.writer is None:
            self.writer = _open_writer(self.cfg, plan)
        data_dir = st.data_dir
        data_dir.mkdir(parents=True, exist_ok=True)
        ctx = ServiceContext(self.name, plan, predict(plan), self.writer, data_dir, st.speed,
                             Journal(data_dir / "inflight"), notify=self._changed.set)
        for entry in ctx.journal.leftovers():  # a killed plate's units: RAM from NVM before anything else
            for line in await restore_units(entry):
                log.warning("bay %s: %s", entry.get("bay"), line)
        self.recover(ctx)
        for b in self.cfg.bay:
            sim, endpoints = None, None
            if b.sim is not None:
                if self.sim_factory is None:
                    raise RuntimeError(f"bay {b.name} is simulated but no simulator was provided")
                sim = await self.sim_factory(b.name, b.sim, st.speed)
                self.sims.append(sim)
            else:
                # holds: BayConfig's validator gives a bay without `sim` a `gimbal`
                endpoints = BayEndpoints(cast(str, b.gimbal), list(b.units))
            self.bays[b.name] = bay = BayController(b.name, ctx, endpoints, sim, b.plate_size, b.accepts_batch,
                                                    b.fixture_id)
            if b.fixture_check_required:
                bay.fixture_gate = FixtureGate(ctx.store, bay.fixture_id,
                                               b.check_interval_h)
                bay.check_fixture()  # the operator's screen says at once when a check is due
        # simulated fixtures with no model yet: characterised first, all bays at once
        await asyncio.gather(*(self._characterise_sim(bay, bay.sim) for bay in self.bays.values()
                               if bay.sim is not None))
        if self.cfg.dashboard is not None:
            self.link = HttpLink(self.cfg.dashboard.url, self.cfg.dashboard.resolve_token(), self.name,
                                 ca_bundle=self.cfg.dashboard.ca_bundle)
        self.ctx = ctx
        await self.apply_retention()  # at start, before the first plate adds to the disk
        self._tasks = [asyncio.create_task(self._report_loop(), name="report"),
                       asyncio.create_task(self._feed_loop(), name="feed"),
                       asyncio.create_task(self._heads_loop(), name="heads"),
                       asyncio.create_task(self._retention_loop(), name="retention")]
        log.info("station %s: %d bays, recipe %s", self.name, len(self.bays), plan.recipe_name)
        return self

    async def _characterise_sim(self, bay: BayController, sim) -> None:
        """A simulated bay whose fixture has no model that covers it: characterise it now, once, as a technician
        would a real one (station/fixture_auto.py); the next start finds the stored model."""
        from station.fixture_use import FixtureModelMissing

        try:
            bay.resolve_fixture()
            return
        except FixtureModelMissing:
            pass
        from station.fixture_auto import characterise_sim_fixture

        await characterise_sim_fixture(sim.settings, bay.fixture_id, bay.ctx.store, bay.ctx.data_dir,
                                       "station service",
                                       say=lambda line: print(f"station: bay {bay.name}: {line}",
                                                              file=sys.stderr, flush=True))

    def recover(self, ctx: ServiceContext) -> int:
        """Record as INTERRUPTED every unit of a plate the last process did not finish."""
        n = 0
        for entry in ctx.journal.leftovers():
            records = interrupted_records(entry, ctx.data_dir / "runs")
            for rec in records:
                self.writer.write_run(rec)
                self.finished.append({"batch_id": entry.get("batch_id"), "command_id": entry.get("command_id"),
                                      "bay": entry["bay"], "serial": rec.serial, "outcome": "INTERRUPTED",
                                      "run_id": str(rec.run_id)})
            log.warning("bay %s: the last plate (%d units) was interrupted; recorded as INTERRUPTED",
                        entry["bay"], len(records))
            ctx.journal.end(entry["bay"])
            n += len(records)
        return n

    def request_shutdown(self) -> None:
        self._stopping.set()

    async def serve(self) -> None:
        await self._stopping.wait()
        await self.shutdown()

    async def shutdown(self, grace_s: float | None = None) -> None:
        """Take no new work; let the cycles in hand finish for `grace_s`, then abort them safely."""
        self._closing = True
        grace = self.cfg.station.shutdown_grace_s if grace_s is None else grace_s
        running = [b.task for b in self.bays.values() if b.task is not None and not b.task.done()]
        if running:
            log.info("shutting down: waiting up to %.0f s for %d cycles to finish", grace, len(running))
            _, pending = await asyncio.wait(running, timeout=grace)
            for b in self.bays.values():
                if b.task in pending and b.engine is not None:
                    b.engine.abort("the station is shutting down")
            if pending:
                await asyncio.wait(pending, timeout=60)
        # the loops end on a flag: a cancel can be swallowed on 3.11 by a wait_for whose wait just finished
        self._loops_stop = True
        self._changed.set()
        self._stopping.set()  # ends the heads loop's hourly wait
        self._retention_wake.set()
        _, late = await asyncio.wait(self._tasks, timeout=3.0) if self._tasks else (set(), set())
        for t in late:
            t.cancel()
        for t in late:
            with contextlib.suppress(BaseException):
                await asyncio.wait_for(t, 5.0)
        with contextlib.suppress(Exception):
            await self._send_report()  # the last word: idle, nothing in hand
        if self.link is not None:
            await self.link.close()
        for sim in self.sims:
            with contextlib.suppress(Exception):
                await sim.stop()
        if self.writer is not None:
            close = self.writer.close
            with contextlib.suppress(Exception):
                close(flush_timeout=5.0) if hasattr(self.writer, "forward_pending") else close()

    # ---- work ------------------------------------------------------------------------------------------
    async def execute(self, cmd: dict) -> dict:
        cid = str(cmd.get("id", ""))
        bay = self.bays.get(cmd.get("bay", ""))
        try:
            if bay is None:
                raise ValueError(f"station {self.name} has no bay {cmd.get('bay')!r}")
            kind = cmd.get("type")
            message = f"{kind} accepted by {bay.name}"
            if kind == "start":
                if self._closing:
                    raise BayBusy("the station is shutting down")
                # each a technician's to clear: a latched gimbal, a due fixture check, no fixture model
                refusal = await bay.check_gimbal() or bay.check_fixture() or bay.model_refusal()
                if refusal:
                    raise BayBusy(refusal)
                bay.start(cmd.get("serials") or [], cmd.get("operator") or "unknown", cmd.get("batch_id"),
                          on_done=self._plate_done(cid), command_id=cid)
            elif kind == "abort":
                bay.abort(cmd.get("reason") or f"aborted by {cmd.get('operator') or 'the dashboard'}")
            elif kind == "clear":
                bay.clear()
                message = f"{bay.name}: plate cleared, ready for the next"
            elif kind == "reset":
                message = await bay.reset(cmd.get("operator"), cmd.get("reason"), cid)
            elif kind in ("stop", "pause", "resume"):
                getattr(bay, kind)()
            else:
                raise ValueError(f"unknown command {kind!r}")
            ack = {"id": cid, "ok": True, "message": message}
        except (BayBusy, ValueError) as exc:
            ack = {"id": cid, "ok": False, "message": str(exc)[:500]}
        self.acks.append(ack)
        self._changed.set()
        return ack

    def _plate_done(self, command_id: str | None):
        def done(bay: BayController, result) -> None:
            rows = []
            for s in bay.last.slots or [{"slot": i + 1, "serial": s, "outcome": "ERROR", "run_id": None}
                                        for i, s in enumerate(bay.serials) if s]:
                if not s.get("serial"):
                    continue
                self.finished.append({"batch_id": bay.batch_id, "command_id": command_id, "bay": bay.name,
                                      "serial": s["serial"], "outcome": s.get("outcome") or "ERROR",
                                      "run_id": s.get("run_id"), "operator_abort": bay.operator_abort})
                rows.append((s["serial"], s.get("run_id") or "", s.get("outcome") or "ERROR"))
            if bay.batch_id == "local":
                self.queue.mark_done(rows)
            self._changed.set()

        return done

    async def _feed_loop(self) -> None:
        """Idle bays that take batch work get the next plate of the station's own queue."""
        idle_s = self.cfg.queue.idle_s
        while not self._loops_stop:
            await asyncio.sleep(0.2)
            if self._closing:
                continue
            for bay in self.bays.values():
                if bay.check_fixture() or bay.model_refusal():  # the bay shows why and takes no plate
                    continue
                last_end = bay.last.ended or 0.0
                if (bay.state != "idle" or not bay.accepts_batch or bay.holding
                        or time.time() - last_end < idle_s):
                    continue
                serials = self.queue.take(bay.plate_size)
                if not serials:
                    break
                if await bay.check_gimbal():  # the bay is faulted now; the plate waits for another bay
                    log.error("bay %s: the gimbal is latched; its plate goes back to the queue", bay.name)
                    self.queue.put_back(serials)
                    continue
                try:
                    bay.start(serials, "queue", "local", on_done=self._plate_done(None))
                except (BayBusy, ValueError) as exc:
                    log.error("bay %s refused a queued plate %s: %s", bay.name, serials, exc)
                    self.queue.mark_done([(s, "", f"REFUSED: {exc}"[:200]) for s in serials])

    # ---- recordings retention ----------------------------------------------------------------------
    @property
    def retention(self) -> RetentionPolicy:
        r = self.cfg.retention
        return RetentionPolicy(r.max_age_days, r.max_total_mb)

    async def apply_retention(self) -> list[dict]:
        """Remove the recordings the policy says (hashing them is file I/O: in a thread), never a running plate's."""
        if not self.retention.active:
            return []
        if (ctx := self.ctx) is None:
            raise RuntimeError("the station service applies retention once it has started")
        keep = {str(e.get("run_uid"))[:8] for e in ctx.journal.entries() if e.get("run_uid")}
        try:
            self._disk = None
            return await asyncio.to_thread(apply_retention, ctx.data_dir / "runs", self.retention, ctx.store,
                                           f"{self.name}:retention", keep)
        except Exception:
            log.exception("retention: the policy could not be applied")
            return []

    async def _retention_loop(self) -> None:
        while not self._loops_stop:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._retention_wake.wait(), timeout=self.cfg.retention.interval_s)
            if self._loops_stop:
                return
            await self.apply_retention()

    # ---- reporting -------------------------------------------------------------------------------------
    def report(self) -> dict:
        fwd = self.writer.status() if hasattr(self.writer, "forward_pending") else None
        return {"station": self.name, "version": __version__, "time": time.time(),
                "heartbeat_s": self.cfg.dashboard.heartbeat_s if self.cfg.dashboard else 1.0,
                "bays": [b.status() for b in self.bays.values()], "acks": list(self.acks)[-100:],
                "forward_pending": int(fwd.get("pending_count") or 0) if fwd else 0,
                "forward_error": (fwd.get("last_error") or None) if fwd else None,
                "finished": list(self.finished)[:512],
                "recordings": self._disk_use()}

    def _disk_use(self) -> dict:
        # a report goes out every heartbeat; listing the recordings once a minute is often enough
        now = time.monotonic()
        if self._disk is None or now - self._disk[0] > 60.0:
            self._disk = (now, disk_use(self.cfg.station.data_dir / "runs", self.retention))
        return self._disk[1]

    async def _report_loop(self) -> None:
        if self.link is None or self.cfg.dashboard is None:  # the link is made only for a [dashboard]
            return
        heartbeat = self.cfg.dashboard.heartbeat_s
        while not self._loops_stop:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), timeout=heartbeat)
            if self._loops_stop:
                return
            self._changed.clear()
            await asyncio.sleep(0.02)  # let a burst of changes go out as one report
            with contextlib.suppress(LinkError):
                await self._send_report()

    async def _heads_loop(self) -> None:
        """A signed chain head at start and every HEADS_INTERVAL_S, even when no run is stored (db/signing.py):
        an idle station's heads still pin the chain, so a rewrite of older rows shows within the hour."""
        publish = getattr(self.writer, "publish_heads", None)
        while publish is not None and not self._loops_stop:
            await asyncio.to_thread(publish)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), self.HEADS_INTERVAL_S)

    async def _send_report(self) -> None:
        if self.link is None:
            return
        rep = self.report()
        commands = await self.link.report(rep)
        self.reports_sent += 1
        # answered: the acks and finished units it carried have arrived
        n_acks, n_fin = len(rep["acks"]), len(rep["finished"])
        self.acks = self.acks[n_acks:] if n_acks <= len(self.acks) else []
        self.finished = self.finished[n_fin:]
        for cmd in commands:
            await self.execute(cmd)


def _open_writer(cfg: StationConfig, plan):
    from db.engine import default_url
    from db.forward import ForwardingStore
    from db.policy import Policy
    from db.signing import HeadPublisher
    from db.store import RecordStore

    policy = Policy(max_attempts={plan.recipe_name: plan.max_attempts})
    local = cfg.station.db or default_url(str(cfg.station.data_dir))
    signer = HeadPublisher.for_station(cfg.station.name, cfg.station.data_dir, cfg.station.heads_file,
                                       cfg.station.key_file)
    if cfg.station.central:
        from db.roles import check_central, refuse_privileged

        if cfg.station.allow_privileged_db:  # a test bench or the demo; never a line
            log.warning("[station] allow_privileged_db: the central login is not checked")
            return ForwardingStore(local, cfg.station.central, policy=policy, signer=signer)
        check_central(cfg.station.central)  # a superuser or the tables' owner could rewrite the records
        return ForwardingStore(local, cfg.station.central, policy=policy, central_check=refuse_privileged,
                               signer=signer)
    return RecordStore(local, policy=policy, signer=signer)
