"""Churn benchmark: the real-time core's tick lateness while 100 tabs connect, reload and flood.

    python bench/bench_churn.py                          # nvmp serve --demo --workers 2, 100 tabs
    python bench/bench_churn.py --workers 0 --json       # the one-process server of today; JSON on stdout
    python bench/bench_churn.py --client-procs 2         # the load tabs split over 2 processes
    python bench/bench_churn.py --server-cmd "env --chdir=/tmp/nvmp-s0 PYTHONPATH=/tmp/nvmp-s0 {python} \\
        -m nvmp.cli.cli serve --host 127.0.0.1 --port {port} --demo --stats-file {stats}"   # an old checkout

The question (issue "tick lateness p99 <= 4 ms while 100 tabs connect, reload and flood"): a FRESH
server (`.venv/bin/nvmp serve --host 127.0.0.1 --port P --demo --stats-file F --workers N`, N = 2 by
default; with --server-cmd, `--workers N` is only appended when --workers is given; {port}, {stats}
and {python} are substituted; run in a temporary directory, stdout and stderr captured to files
there), then back-to-back phases (--phase-seconds each, default 10):

  1. connect: --tabs (100) tabs connect all at once (not ramped), then stay and receive.
  2. reload:  the tabs stay; --reload-rate (10) tabs per second, evenly spaced, close their
              websocket and open a new one at once (a page reload: a new session; the old socket's
              close handshake runs in the background, as a browser's unload does not wait for it).
              Reloaded tabs are drawn round-robin from the "reload pool": the tabs that are neither
              observers nor flooders, so the number of open tabs stays ~--tabs.
  3. flood:   the tabs stay; --flooders (5) of them send GuiUpdateMessage on their own roll slider
              (uuid read from the GUI messages the server sent that tab, as bench_attack.py's
              flood-slider) at --flood-rate (2,000) messages/s each, values alternating.
  4. after:   --after-seconds (5) quiet.

Every second (on a clock shared by all phases, so phase boundaries fall on samples) the core's stats
file is read: "tick_lateness_ms" p50/p99/max, "ticks", "sessions", "uptime_s", "pid". Those figures
are ROLLING over the core's last ~10 s, not per second: a reading 3 s into a phase still holds 7 s
of the previous one. Per phase the report gives the max of the per-second p99 readings, the p99 of
the phase's LAST reading (for a 10 s phase that window is the phase itself; for the 5 s `after`
phase it still holds the flood's last 5 s), the max of the per-second max readings, and the tick
rate from the ticks counted over the phase (delta "ticks" / delta "uptime_s" between the last
readings of the previous phase and of this one).

Pose frames/s are those of the steady observer tabs (--observers, default 20: the first tab
indices; they never reload nor flood): per observer over the phase (in `connect` from its first
pose frame on), min / median, and the worst single second (min over observers and seconds). The
other tabs are counted as receiving or not; the reloads' time from close to the new session's first
pose frame (p50 / max) and the failures (an error, or no pose frame by the end of the run) are
reported, as are the flood's achieved rates.

Then, unless --recover-max 0, the sampling goes on (up to --recover-max s, default 60) until
--recovered-seconds (3) seconds in a row in which every observer got 50..70 pose frames
(--recovered-fps 50; a backlog flushed at once is not steady): the time from the flood's end to the
start of that run is reported ("recovery"; those seconds are in --json's per_second, not in a phase).

Server CPU covers the server's whole process tree by role (supervisor / core / web / jobs;
bench_serve.ServerTree + TreeCpu, re-scanned every second), 100 % = one core. A web worker process
appearing after the start, a change of the core's pid in the stats file, the supervisor's
"web worker N exited" line, or server stderr lines with Traceback / Error / Exception are listed as
"odd" (stderr split into what it printed during the run and what came once it was told to stop).
The load clients' CPU is that of this process and every --client-procs process (the busiest is
checked: above 85 % of a core the clients may be what is late, not the server), and the machine's
idle % comes from /proc/stat, as does "other CPU": the machine's busy time minus the server tree
and the load clients, i.e. whatever else ran (another benchmark, a test run) during the phase.

The tabs are bench_serve.Client (raw viser websocket: camera message, shallow decode, pose frames
counted) and, for the flooders, bench_attack.Tab (which reads its GUI) driven by
bench_attack.paced. With --client-procs K the tabs are spread over K processes of this script (tab
i in process i % K; one JSON line per request on its stdin, one per reply on its stdout, as
bench_serve.RemoteClients, whose request plumbing is reused); counts carry the worker's own
perf_counter (CLOCK_MONOTONIC, shared by all processes), so a slow reply does not skew a rate.

Output: a Markdown table (one row per phase), goal p99 <= 4 ms per phase, odd things; with --json
the whole result as JSON on stdout and the table on stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
import bench_attack as ba  # noqa: E402
import bench_serve as bs  # noqa: E402

DEFAULT_SERVER_CMD = bs.DEFAULT_SERVER_CMD  # .venv/bin/nvmp serve --host 127.0.0.1 --port {port} --demo --stats-file
DEFAULT_WORKERS = 2
GOAL_P99_MS = bs.GOAL_LATENESS_P99_MS  # 4 ms
ODD_WORDS = ("Traceback", "Error", "Exception", "exited", "restart", "WARNING", "dropping")

log = bs.log
r = bs.r
fmt = bs.fmt


# ----------------------------------------------------------------------------------------------------
# The tabs of one process: observers / load / reload-pool tabs (bench_serve.Client), flooders (bench_attack.Tab)


class TabGroup:
    """All the tabs living in one process. Each method is also a request of the worker protocol."""

    def __init__(self, uri: str, slider: str, connect_timeout: float) -> None:
        self.uri, self.slider, self.connect_timeout = uri, slider, connect_timeout
        self.clients: dict[int, tuple[bs.Client, asyncio.Task, asyncio.Event]] = {}
        self.roles: dict[int, str] = {}
        self.flooders: dict[int, ba.Tab] = {}
        self.flooder_ready: dict[int, float] = {}
        self.flooder_error: dict[int, str] = {}
        self.background: set[asyncio.Task] = set()
        self.reloads: list[dict] = []  # {"idx", "t", "client", "early"}
        self.flood_tasks: dict[int, asyncio.Task] = {}
        self.t_add: dict[int, float] = {}

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.create_task(coro)
        self.background.add(task)
        task.add_done_callback(self.background.discard)
        return task

    def _start_client(self, idx: int) -> bs.Client:
        c, stop = bs.Client(idx), asyncio.Event()
        self.clients[idx] = (c, asyncio.create_task(c.run(self.uri, stop)), stop)
        return c

    async def _connect_flooder(self, idx: int, tab: ba.Tab) -> None:
        try:
            await tab.connect(self.uri, self.slider, self.connect_timeout)
            self.flooder_ready[idx] = time.perf_counter()
        except Exception as e:  # noqa: BLE001
            self.flooder_error[idx] = f"{type(e).__name__}: {e}"

    async def add(self, specs: list[list]) -> dict:
        """specs: [[idx, role], ...], role in observer / load / pool / flooder; all started at once."""
        now = time.perf_counter()
        for idx, role in specs:
            self.roles[idx] = role
            self.t_add[idx] = now
            if role == "flooder":
                tab = ba.Tab(f"flooder{idx}")
                self.flooders[idx] = tab
                self._spawn(self._connect_flooder(idx, tab))
            else:
                self._start_client(idx)
        return {"ok": True}

    async def snapshot(self) -> dict:
        """Observers' pose counts (with this process's clock), and how many tabs receive / are open."""
        t = time.perf_counter()
        obs = {
            str(i): [ba.pose_count(c), c.first_pose]
            for i, (c, _, _) in self.clients.items()
            if self.roles[i] == "observer"
        }
        clients = [c for c, _, _ in self.clients.values()]
        errors = [c.error for c in clients if c.error] + list(self.flooder_error.values())
        return {
            "t": t,
            "obs": obs,
            "tabs": len(clients) + len(self.flooders),
            "receiving": sum(c.first_pose is not None for c in clients) + len(self.flooder_ready),
            "connected": sum(c.connected for c in clients)
            + sum(tab.ws is not None and not tab.closed.is_set() for tab in self.flooders.values()),
            "errors": len(errors),
            "error_samples": errors[:3],
        }

    async def first_poses(self) -> dict:
        """Per tab: seconds from its add to its first pose frame (flooders: to its GUI), or None."""
        out = {}
        for i, (c, _, _) in self.clients.items():
            if i in self.t_add:
                out[str(i)] = None if c.first_pose is None else c.first_pose - self.t_add[i]
        for i in self.flooders:
            out[str(i)] = self.flooder_ready[i] - self.t_add[i] if i in self.flooder_ready else None
        return out

    async def _close_client(self, c: bs.Client, task: asyncio.Task) -> None:
        if c.ws is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(c.ws.close(), 5.0)
        if not task.done():
            task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task

    async def reload(self, idx: int) -> dict:
        """A page reload: the old socket closes (in the background), a new one opens at once."""
        c, task, stop = self.clients[idx]
        stop.set()  # its end is not an error
        self.t_add.pop(idx, None)
        self._spawn(self._close_client(c, task))
        t = time.perf_counter()
        new = self._start_client(idx)
        self.reloads.append({"idx": idx, "t": t, "client": new, "early": c.first_pose is None})
        return {"ok": True}

    async def reload_report(self) -> dict:
        return {
            "reloads": [
                {
                    "idx": x["idx"],
                    "t": x["t"],
                    "first_pose_s": None if x["client"].first_pose is None else x["client"].first_pose - x["t"],
                    "error": x["client"].error,
                    "early": x["early"],
                }
                for x in self.reloads
            ]
        }

    async def flood(self, rate: float, duration: float) -> dict:
        """Every flooder of this process starts sending its roll slider's GuiUpdateMessage at `rate`/s."""
        out = {}
        for idx, tab in self.flooders.items():
            try:
                uid = tab.require(self.slider, ("GuiSliderMessage",))
            except Exception as e:  # noqa: BLE001
                out[str(idx)] = f"{type(e).__name__}: {e}"
                continue
            msgs = [ba.update_message(uid, v) for v in (0.05, -0.05, 0.1, -0.1)]
            self.flood_tasks[idx] = self._spawn(ba.paced(tab, msgs, rate, duration))
            out[str(idx)] = "started"
        return {"flooders": out}

    async def flood_report(self, timeout: float) -> dict:
        out = {}
        for idx, task in self.flood_tasks.items():
            try:
                out[str(idx)] = await asyncio.wait_for(asyncio.shield(task), timeout)
            except TimeoutError:
                task.cancel()
                out[str(idx)] = {"error": f"send still blocked {timeout:.0f} s after the flood's end"}
        return {"floods": out}

    async def close(self) -> dict:
        for _c, _task, stop in list(self.clients.values()):
            stop.set()
        await asyncio.gather(*(self._close_client(c, t) for c, t, _ in self.clients.values()))
        for tab in self.flooders.values():
            await tab.close()
        for task in list(self.background):
            task.cancel()
        await asyncio.gather(*self.background, return_exceptions=True)
        return {"ok": True}

    async def handle(self, msg: dict) -> dict:
        cmd = msg["cmd"]
        if cmd == "ping":
            return {"ok": True, "pid": os.getpid()}
        if cmd == "add":
            return await self.add(msg["specs"])
        if cmd == "snapshot":
            return await self.snapshot()
        if cmd == "first_poses":
            return await self.first_poses()
        if cmd == "reload":
            return await self.reload(msg["idx"])
        if cmd == "reload_report":
            return await self.reload_report()
        if cmd == "flood":
            return await self.flood(msg["rate"], msg["duration"])
        if cmd == "flood_report":
            return await self.flood_report(msg["timeout"])
        if cmd == "quit":
            return await self.close()
        raise ValueError(cmd)


class LocalTabs:
    """Every tab in this process."""

    def __init__(self, uri: str, slider: str, connect_timeout: float) -> None:
        self.group = TabGroup(uri, slider, connect_timeout)

    def pids(self) -> list[int]:
        return []

    async def open(self) -> None:
        pass

    async def add(self, specs: list[list]) -> None:
        await self.group.add(specs)

    async def snapshots(self) -> list[dict]:
        return [await self.group.snapshot()]

    async def all(self, cmd: str, **kw: object) -> list[dict]:
        return [await self.group.handle({"cmd": cmd, **kw})]

    async def reload(self, idx: int) -> None:
        await self.group.reload(idx)

    async def close(self) -> None:
        await self.group.close()


class RemoteTabs(bs.RemoteClients):
    """The tabs over K processes of this script (`--_churn-worker URI`); tab i in process i % K.
    bench_serve.RemoteClients' JSON-lines plumbing (_ask / _all / close), one request at a time per
    process (the reload scheduler, the flood and the per-second sampler run concurrently)."""

    def __init__(self, k: int, uri: str, slider: str, connect_timeout: float) -> None:
        super().__init__(k, uri)
        self.slider, self.connect_timeout = slider, connect_timeout
        self.locks = [asyncio.Lock() for _ in range(k)]

    async def open(self) -> None:
        for _ in range(self.k):
            self.procs.append(
                await asyncio.create_subprocess_exec(
                    sys.executable, str(Path(__file__).resolve()), "--_churn-worker", self.uri,
                    "--slider", self.slider, "--connect-timeout", str(self.connect_timeout),
                    stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, limit=1 << 28,
                )
            )  # fmt: skip
        await self._all({"cmd": "ping"})

    async def _ask(self, j: int, msg: dict) -> dict:
        async with self.locks[j]:
            return await super()._ask(j, msg)

    async def add(self, specs: list[list]) -> None:
        parts = [[s for s in specs if s[0] % self.k == j] for j in range(self.k)]
        await asyncio.gather(*(self._ask(j, {"cmd": "add", "specs": p}) for j, p in enumerate(parts) if p))

    async def snapshots(self) -> list[dict]:
        return await self._all({"cmd": "snapshot"})

    async def all(self, cmd: str, **kw: object) -> list[dict]:
        return await self._all({"cmd": cmd, **kw})

    async def reload(self, idx: int) -> None:
        await self._ask(idx % self.k, {"cmd": "reload", "idx": idx})


async def churn_worker(uri: str, slider: str, connect_timeout: float) -> None:
    """--_churn-worker: serve RemoteTabs' requests (stdin) with a TabGroup (replies on stdout)."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=1 << 24)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    group = TabGroup(uri, slider, connect_timeout)
    out = sys.stdout.buffer
    while line := await reader.readline():
        msg = json.loads(line)
        reply = await group.handle(msg)
        out.write(json.dumps(reply, default=float).encode() + b"\n")
        out.flush()
        if msg["cmd"] == "quit":
            return
    await group.close()  # the coordinator went away


# ----------------------------------------------------------------------------------------------------
# The server (stdout and stderr to their own files, in a temporary directory)


class ChurnServer(ba.AttackServer):
    def stop(self, tree_keys: list[tuple[int, int]] = ()) -> tuple[int | None, list[str]]:
        out = bs.ServerProc.stop(self, tree_keys)
        self.err_file.close()
        return out


# ----------------------------------------------------------------------------------------------------
# The per-second sampler


class Sampler:
    """Once a second, on the clock t0 + k: the stats file, the server tree's CPU by role, the load
    clients' CPU, the machine's idle %, the tabs' snapshots, the web worker processes."""

    def __init__(self, server: ChurnServer, tree: bs.ServerTree, stats_path: Path, tabs, client_pids: list[int]):
        self.server, self.tree, self.stats_path, self.tabs = server, tree, stats_path, tabs
        self.client_pids = sorted({os.getpid(), *client_pids})
        self.samples: list[dict] = []
        self.cpu: bs.TreeCpu | None = None
        self.web_keys_seen: dict[tuple[int, int], float] = {}
        self.core_pids: list[int] = []

    async def take(self, t_rel: float) -> dict:
        first = self.cpu is None
        if first:
            self.cpu = bs.TreeCpu(self.tree)
            dt, roles = 0.0, dict.fromkeys(bs.ROLES, 0.0)
        else:
            dt, roles = self.cpu.step()
        for key, (role, _) in self.cpu.prev.items():
            if role == "web" and key not in self.web_keys_seen:
                self.web_keys_seen[key] = t_rel
        st = bs.read_stats(self.stats_path)
        if st and st.get("pid") and (not self.core_pids or self.core_pids[-1] != st["pid"]):
            self.core_pids.append(st["pid"])
        snaps = await self.tabs.snapshots()
        obs: dict[str, list] = {}
        for s in snaps:
            for i, (n, fp) in s["obs"].items():
                obs[i] = [n, s["t"], fp]
        sample = {
            "t": t_rel,
            "dt": dt,
            "server_cpu_s": roles,
            "client_cpu_total_s": {p: bs.pid_cpu_seconds(p) for p in self.client_pids},
            "machine": bs.machine_cpu_times(),
            "stats": st,
            "obs": obs,
            "tabs": sum(s["tabs"] for s in snaps),
            "receiving": sum(s["receiving"] for s in snaps),
            "connected": sum(s["connected"] for s in snaps),
            "errors": sum(s["errors"] for s in snaps),
            "error_samples": [e for s in snaps for e in s["error_samples"]][:3],
            "web_procs": sum(role == "web" for role, _ in self.cpu.prev.values()),
            "alive": self.server.alive(),
        }
        self.samples.append(sample)
        return sample


async def sleep_until(t: float) -> None:
    d = t - time.perf_counter()
    if d > 0:
        await asyncio.sleep(d)


# ----------------------------------------------------------------------------------------------------
# The run


def roles_of(args: argparse.Namespace) -> list[list]:
    n, n_obs, n_fl = args.tabs, args.observers, args.flooders
    specs = []
    for i in range(n):
        role = "observer" if i < n_obs else "flooder" if i >= n - n_fl else "pool"
        specs.append([i, role])
    return specs


async def run(args: argparse.Namespace) -> dict:
    workdir = Path(tempfile.mkdtemp(prefix="nvmp-bench-churn-"))
    port = args.port or bs.free_port()
    stats_path = workdir / "stats.json"
    template = args.server_cmd or DEFAULT_SERVER_CMD
    workers = args.workers if args.workers is not None else (None if args.server_cmd else DEFAULT_WORKERS)
    if workers is not None:
        template += f" --workers {workers}"
    cmd = shlex.split(template.format(port=port, stats=str(stats_path), python=sys.executable))
    specs = roles_of(args)
    pool = [i for i, role in specs if role == "pool"]
    flooders = [i for i, role in specs if role == "flooder"]
    ps, after_s = args.phase_seconds, args.after_seconds
    phases = [
        ("connect", 0, ps),
        ("reload", ps, 2 * ps),
        ("flood", 2 * ps, 3 * ps),
        ("after", 3 * ps, 3 * ps + after_s),
    ]
    result: dict = {
        "config": {
            "server_cmd": shlex.join(cmd),
            "workers": workers,
            "tabs": args.tabs,
            "observers": args.observers,
            "reload_pool": len(pool),
            "reload_rate": args.reload_rate,
            "flooders": len(flooders),
            "flood_rate": args.flood_rate,
            "phase_seconds": ps,
            "after_seconds": after_s,
            "client_procs": args.client_procs,
            "slider": args.slider,
            "cpus": bs.NCPU,
            "python": sys.version.split()[0],
            "workdir": str(workdir),
        },
        "loadavg_start": [round(x, 2) for x in os.getloadavg()],
    }
    log(f"[churn] starting server: {shlex.join(cmd)}  (cwd {workdir})")
    server = ChurnServer(cmd, workdir, dict(os.environ))
    tree = bs.ServerTree(server.pid)
    tabs = None
    last_keys: list[tuple[int, int]] = []
    try:
        actual = await server.wait_url(args.start_timeout)
        uri = f"ws://127.0.0.1:{actual}"
        tabs = (
            RemoteTabs(args.client_procs, uri, args.slider, args.connect_timeout)
            if args.client_procs > 1
            else LocalTabs(uri, args.slider, args.connect_timeout)
        )
        await tabs.open()
        await asyncio.sleep(args.idle)
        result["stats_idle"] = bs.read_stats(stats_path)
        sampler = Sampler(server, tree, stats_path, tabs, tabs.pids())

        t0 = time.perf_counter()
        await sampler.take(0.0)
        end = t0 + phases[-1][2]
        flood_end = phases[2][2]
        stop_sampling = asyncio.Event()
        recovery: dict = {
            "fps_threshold": args.recovered_fps,
            "seconds": args.recovered_seconds,
            "max_wait_s": args.recover_max,
            "flood_end_t": flood_end,
        }

        def recovered_at() -> float | None:
            """Seconds from the flood's end to the start of the first run of --recovered-seconds steady
            seconds: every observer got between --recovered-fps and 2 x 60 - --recovered-fps pose frames
            (a backlog flushed at once, e.g. 150 frames in a second after none, is not steady)."""
            lo, hi = args.recovered_fps, 2 * bs.RATE_HZ - args.recovered_fps
            streak = 0
            ss = sampler.samples
            for a, b in zip(ss, ss[1:], strict=False):
                if b["t"] <= flood_end:
                    continue
                fps = observer_fps(a, b, True)
                steady = bool(fps) and len(fps) == len(b["obs"]) and lo <= min(fps) and max(fps) <= hi
                streak = streak + 1 if steady else 0
                if streak >= args.recovered_seconds:
                    return b["t"] - streak - flood_end
            return None

        async def sample_loop() -> None:
            k = 1
            while True:
                if t0 + k > end + 1e-6 and (t0 + k > end + args.recover_max + 1e-6 or recovered_at() is not None):
                    break
                await sleep_until(t0 + k)
                s = await sampler.take(float(k))
                if not s["alive"]:
                    log(f"[churn] WARNING: the server exited at t={k} s")
                    break
                k += 1
            recovery["observers_recovered_s_after_flood"] = recovered_at()
            recovery["sampled_until_s"] = sampler.samples[-1]["t"]
            stop_sampling.set()

        sampling = asyncio.create_task(sample_loop())

        # 1. connect: every tab at once
        log(f"[churn] connect: {args.tabs} tabs at once ({args.observers} observers, {len(flooders)} flooders)")
        await tabs.add(specs)
        await sleep_until(t0 + phases[0][2])
        fps_connect = {k: v for part in await tabs.all("first_poses") for k, v in part.items()}
        got = [v for v in fps_connect.values() if v is not None]
        result["connect"] = {
            "receiving_at_phase_end": len(got),
            "first_pose_s": {"p50": r(pct(got, 50), 2), "p90": r(pct(got, 90), 2), "max": r(max(got, default=None), 2)},
        }
        log(f"[churn] connect: {len(got)}/{args.tabs} receiving after {ps:.0f} s; first pose {result['connect']}")

        # 2. reload: rate per second, evenly spaced, round-robin over the pool
        n_reloads = int(round(args.reload_rate * ps))
        log(f"[churn] reload: {n_reloads} reloads over {ps:.0f} s from a pool of {len(pool)}")
        reload_tasks = []
        if pool and n_reloads:
            for j in range(n_reloads):
                await sleep_until(t0 + phases[1][1] + j / args.reload_rate)
                reload_tasks.append(asyncio.create_task(tabs.reload(pool[j % len(pool)])))
        await sleep_until(t0 + phases[1][2])
        await asyncio.gather(*reload_tasks, return_exceptions=True)

        # 3. flood
        log(f"[churn] flood: {len(flooders)} tabs x {args.flood_rate:.0f} messages/s for {ps:.0f} s")
        started = await tabs.all("flood", rate=args.flood_rate, duration=ps)
        result["flood_start"] = {k: v for part in started for k, v in part["flooders"].items()}
        await sleep_until(t0 + phases[2][2])

        # 4. after
        log(f"[churn] after: {after_s:.0f} s quiet")
        floods = await tabs.all("flood_report", timeout=after_s)
        result["floods"] = {k: v for part in floods for k, v in part["floods"].items()}
        if args.recover_max > 0:
            log(
                f"[churn] then up to {args.recover_max:.0f} s more until every observer gets"
                f" >= {args.recovered_fps:g} f/s"
            )
        await stop_sampling.wait()
        await sampling
        result["recovery"] = recovery
        result["stderr_lines_during_run"] = len(server.stderr_lines())
        reloads = [x for part in await tabs.all("reload_report") for x in part["reloads"]]
        result["reloads"] = reload_summary(reloads, t0 + phases[-1][2])
        last_keys = list(sampler.cpu.prev)
        result["phases"] = summarise_phases(sampler, phases, result)
        result["per_second"] = per_second_rows(sampler)
        result["odd"] = odd_things(sampler, server, result)
    finally:
        if tabs is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(tabs.close(), 30)
        if server.alive():
            last_keys = list(tree.sample()) or last_keys
        rc, leftovers = server.stop(last_keys)
        result["server_exit_code"] = rc
        result["server_leftovers_killed"] = leftovers
        result["server_stderr"] = str(server.err_path)
        result["server_stdout"] = str(server.log_path)
        lines = server.stderr_lines()
        n_run = result.get("stderr_lines_during_run", len(lines))
        result["server_stderr_odd_lines"] = odd_lines(lines[:n_run])
        result["server_stderr_odd_lines_at_shutdown"] = odd_lines(lines[n_run:])
        result["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    return result


def pct(values: list[float], q: float) -> float | None:
    return bs.pct(values, q) if values else None


def reload_summary(reloads: list[dict], t_end: float) -> dict:
    ok = [x["first_pose_s"] for x in reloads if x["first_pose_s"] is not None]
    failed = [x for x in reloads if x["first_pose_s"] is None]
    return {
        "count": len(reloads),
        "receiving_again": len(ok),
        "failed": len(failed),
        "failed_samples": [
            {"idx": x["idx"], "error": x["error"], "t_before_end_s": r(t_end - x["t"], 2)} for x in failed
        ][:5],
        "reloaded_before_first_pose": sum(x["early"] for x in reloads),
        "first_pose_s": {"p50": r(pct(ok, 50), 3), "p90": r(pct(ok, 90), 3), "max": r(max(ok, default=None), 3)},
    }


def samples_in(sampler: Sampler, start: float, stop: float) -> list[dict]:
    """The samples whose one-second interval lies in (start, stop]."""
    return [s for s in sampler.samples if start < s["t"] <= stop + 1e-6]


def sample_at(sampler: Sampler, t: float) -> dict | None:
    return min(sampler.samples, key=lambda s: abs(s["t"] - t), default=None)


def observer_fps(s0: dict, s1: dict, receiving_only: bool = False) -> list[float]:
    """Each observer's pose frames/s between two samples, from max(s0's time, its first pose frame);
    0 if it had none by s1. receiving_only: only the observers already receiving at s0 (per-second)."""
    out = []
    for i, (n1, t1, fp) in s1["obs"].items():
        n0, ta, _ = s0["obs"].get(i, (0, None, None))
        if receiving_only and (ta is None or fp is None or fp > ta):
            continue
        start = max((x for x in (ta, fp) if x is not None), default=None)
        out.append(0.0 if fp is None or start is None or t1 <= start else (n1 - n0) / (t1 - start))
    return out


def summarise_phases(sampler: Sampler, phases: list[tuple], result: dict) -> list[dict]:
    rows = []
    for name, start, stop in phases:
        ss = samples_in(sampler, start, stop)
        s_start, s_end = sample_at(sampler, start), sample_at(sampler, stop)
        if not ss or s_start is None or s_end is None:
            rows.append({"phase": name, "samples": len(ss)})
            continue
        stats = [s["stats"] for s in ss if s["stats"]]
        lat = [st.get("tick_lateness_ms") or {} for st in stats]
        wall = sum(s["dt"] for s in ss)
        by_role = {k: sum(s["server_cpu_s"][k] for s in ss) for k in bs.ROLES}
        c0, c1 = s_start["client_cpu_total_s"], s_end["client_cpu_total_s"]
        client_pct = {p: 100 * (c1[p] - c0[p]) / wall for p in c1} if wall > 0 else {}
        fps = observer_fps(s_start, s_end)
        # worst second: min over observers and one-second intervals of the phase
        prev = [s_start, *ss]
        per_sec_min = [min(observer_fps(a, b, True), default=None) for a, b in zip(prev, prev[1:], strict=False)]
        per_sec_min = [x for x in per_sec_min if x is not None]
        st0, st1 = s_start["stats"] or {}, s_end["stats"] or {}
        ticks = rate = None
        if "ticks" in st0 and "ticks" in st1:
            ticks = st1["ticks"] - st0["ticks"]
            du = (st1.get("uptime_s") or 0) - (st0.get("uptime_s") or 0)
            rate = ticks / du if du > 0 else None
        row = {
            "phase": name,
            "seconds": r(wall, 2),
            "samples": len(ss),
            "p99_ms_max_of_readings": r(max((x.get("p99", 0.0) for x in lat), default=None), 2),
            "p99_ms_last_reading": r((st1.get("tick_lateness_ms") or {}).get("p99"), 2),
            "p50_ms_last_reading": r((st1.get("tick_lateness_ms") or {}).get("p50"), 2),
            "max_ms_max_of_readings": r(max((x.get("max", 0.0) for x in lat), default=None), 2),
            "p99_ms_readings": [r(x.get("p99"), 2) for x in lat],
            "max_ms_readings": [r(x.get("max"), 2) for x in lat],
            "ticks": ticks,
            "rate_hz": r(rate, 2),
            "rate_hz_rolling_min": r(min((st.get("rate_hz", 0.0) for st in stats), default=None), 2),
            "sessions_end": st1.get("sessions"),
            "tabs_receiving_end": s_end["receiving"],
            "tabs_connected_end": s_end["connected"],
            "client_errors_end": s_end["errors"],
            "observers_fps_min": r(min(fps, default=None)),
            "observers_fps_median": r(statistics.median(fps) if fps else None),
            "observers_worst_second_fps": r(min(per_sec_min, default=None)),
            "server_cpu_pct": r(100 * sum(by_role.values()) / wall) if wall > 0 else None,
            "server_cpu_by_role_pct": bs.cpu_role_pct(by_role, wall),
            "web_procs_end": s_end["web_procs"],
            "client_cpu_pct": r(sum(client_pct.values())),
            "client_cpu_pct_by_proc": {
                ("coordinator" if p == os.getpid() else f"clients-pid{p}"): r(v) for p, v in client_pct.items()
            },
            "client_cpu_pct_busiest_proc": r(max(client_pct.values(), default=None)),
            "machine_idle_pct": r(bs.idle_pct(s_start["machine"], s_end["machine"])),
            "other_cpu_pct": r(other_cpu_pct(s_start, s_end, ss)),
            "goal_p99_le_4ms": max((x.get("p99", 0.0) for x in lat), default=1e9) <= GOAL_P99_MS,
        }
        if name == "connect":
            row["event"] = result.get("connect")
        elif name == "reload":
            row["event"] = result.get("reloads")
        elif name == "flood":
            row["event"] = result.get("floods")
        rows.append(row)
    return rows


def other_cpu_pct(s0: dict, s1: dict, ss: list[dict]) -> float | None:
    """CPU of everything but the server tree and the load clients (100 % = one core): the machine's busy
    jiffies (/proc/stat) minus both. More than a few % means something else ran during the window."""
    wall = sum(s["dt"] for s in ss)
    if wall <= 0:
        return None
    (i0, t0), (i1, t1) = s0["machine"], s1["machine"]
    busy = ((t1 - t0) - (i1 - i0)) / bs.CLK_TCK
    server = sum(sum(s["server_cpu_s"].values()) for s in ss)
    c0, c1 = s0["client_cpu_total_s"], s1["client_cpu_total_s"]
    clients = sum(c1[p] - c0.get(p, 0.0) for p in c1)
    return 100 * (busy - server - clients) / wall


def per_second_rows(sampler: Sampler) -> list[dict]:
    out = []
    for a, b in zip(sampler.samples, sampler.samples[1:], strict=False):
        st = b["stats"] or {}
        lat = st.get("tick_lateness_ms") or {}
        fps = observer_fps(a, b, True)
        out.append(
            {
                "t": b["t"],
                "p99_ms_rolling10s": r(lat.get("p99"), 2),
                "max_ms_rolling10s": r(lat.get("max"), 2),
                "ticks": st.get("ticks"),
                "sessions": st.get("sessions"),
                "server_cpu_pct": r(100 * sum(b["server_cpu_s"].values()) / b["dt"]) if b["dt"] > 0 else None,
                "core_cpu_pct": r(100 * b["server_cpu_s"]["core"] / b["dt"]) if b["dt"] > 0 else None,
                "observers_fps_min": r(min(fps, default=None)),
                "observers_fps_median": r(statistics.median(fps) if fps else None),
                "receiving": b["receiving"],
                "connected": b["connected"],
                "machine_idle_pct": r(bs.idle_pct(a["machine"], b["machine"])),
                "other_cpu_pct": r(other_cpu_pct(a, b, [b])),
            }
        )
    return out


def odd_lines(lines: list[str]) -> dict:
    hits = [ln for ln in lines if any(w in ln for w in ODD_WORDS)]
    distinct: list[str] = []
    for ln in hits:
        if ln[:160] not in distinct:
            distinct.append(ln[:160])
    return {"lines_total": len(lines), "odd_lines": len(hits), "first_distinct": distinct[:8]}


def odd_things(sampler: Sampler, server: ChurnServer, result: dict) -> list[str]:
    odd = []
    late_webs = sorted(t for t in sampler.web_keys_seen.values() if t > 0)
    if late_webs:
        odd.append(f"{len(late_webs)} web worker process(es) appeared during the run (restart?) at t={late_webs} s")
    if len(sampler.core_pids) > 1:
        odd.append(f"the core's pid changed: {sampler.core_pids}")
    if not all(s["alive"] for s in sampler.samples):
        odd.append("the server exited during the run")
    rl = result.get("reloads") or {}
    if rl.get("failed"):
        odd.append(f"{rl['failed']} of {rl['count']} reloads got no pose frame: {rl.get('failed_samples')}")
    for idx, f in (result.get("floods") or {}).items():
        if "error" in f:
            odd.append(f"flooder {idx}: {f['error']}")
    for idx, f in (result.get("flood_start") or {}).items():
        if f != "started":
            odd.append(f"flooder {idx} did not start: {f}")
    last = sampler.samples[-1] if sampler.samples else None
    if last and last["errors"]:
        odd.append(f"{last['errors']} tab errors at the end, e.g. {last['error_samples']}")
    return odd


# ----------------------------------------------------------------------------------------------------
# Report


def event_text(row: dict) -> str:
    ev = row.get("event")
    if not ev:
        return ""
    if row["phase"] == "connect":
        fp = ev["first_pose_s"]
        return (
            f"{ev['receiving_at_phase_end']} receiving; first pose p50 {fmt(fp['p50'], 2)} / max {fmt(fp['max'], 2)} s"
        )
    if row["phase"] == "reload":
        fp = ev["first_pose_s"]
        return (
            f"{ev['count']} reloads, {ev['failed']} failed; close -> new first pose p50"
            f" {fmt(None if fp['p50'] is None else fp['p50'] * 1000, 0)} / max"
            f" {fmt(None if fp['max'] is None else fp['max'] * 1000, 0)} ms"
        )
    if row["phase"] == "flood":
        rates = [f.get("achieved_rate") for f in ev.values() if isinstance(f, dict) and "achieved_rate" in f]
        errs = sum(isinstance(f, dict) and "error" in f for f in ev.values())
        return f"{len(rates)} flooders at {', '.join(fmt(x, 0) for x in rates)} msgs/s" + (
            f"; {errs} errors" if errs else ""
        )
    return ""


def print_table(result: dict, out=sys.stdout) -> None:
    cols = (
        "phase", "tick lateness p99 ms (max of 1-s readings, rolling 10 s)", "p99 ms at phase end",
        "max ms", "rate Hz", "ticks", "sessions end", "observers f/s min / median (worst second)",
        "server CPU %", "core / web / sup / jobs %", "load clients CPU % (busiest proc)", "machine idle %",
        "other CPU %",
        "p99 <= 4 ms", "events",
    )  # fmt: skip
    print("| " + " | ".join(cols) + " |", file=out)
    print("|" + "---|" * len(cols), file=out)
    for w in result.get("phases", []):
        if "p99_ms_max_of_readings" not in w:
            print(f"| {w['phase']} | (no samples) |", file=out)
            continue
        br = w["server_cpu_by_role_pct"]
        cells = (
            w["phase"], fmt(w["p99_ms_max_of_readings"], 2), fmt(w["p99_ms_last_reading"], 2),
            fmt(w["max_ms_max_of_readings"], 2), fmt(w["rate_hz"], 2), w["ticks"], w["sessions_end"],
            f"{fmt(w['observers_fps_min'])} / {fmt(w['observers_fps_median'])}"
            f" ({fmt(w['observers_worst_second_fps'])})",
            fmt(w["server_cpu_pct"]),
            f"{fmt(br['core'])} / {fmt(br['web'])} / {fmt(br['supervisor'])} / {fmt(br['jobs'])}",
            f"{fmt(w['client_cpu_pct'])} ({fmt(w['client_cpu_pct_busiest_proc'])})", fmt(w["machine_idle_pct"]),
            fmt(w["other_cpu_pct"]),
            "PASS" if w["goal_p99_le_4ms"] else "FAIL", event_text(w),
        )  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |", file=out)


def print_report(result: dict, out=sys.stdout) -> None:
    cfg = result["config"]
    print(
        f"NVMP churn benchmark: {cfg['server_cmd']}\n"
        f"  {cfg['tabs']} tabs ({cfg['observers']} observers, reload pool {cfg['reload_pool']},"
        f" {cfg['flooders']} flooders), reload {cfg['reload_rate']:g}/s, flood {cfg['flood_rate']:g} msgs/s each,"
        f" phases {cfg['phase_seconds']:g} s (after {cfg['after_seconds']:g} s), {cfg['client_procs']} load-client"
        f" process(es), {cfg['cpus']} CPUs; load average {result['loadavg_start']} -> {result['loadavg_end']}",
        file=out,
    )
    idle = (result.get("stats_idle") or {}).get("tick_lateness_ms") or {}
    print(
        f"  idle server before the tabs: tick lateness p99 {fmt(idle.get('p99'), 2)}"
        f" / max {fmt(idle.get('max'), 2)} ms",
        file=out,
    )
    print(
        "  tick lateness figures are the core's ROLLING ~10 s window read once a second: a phase's first"
        " readings still hold the previous phase; 'p99 at phase end' is the window ending with the phase.",
        file=out,
    )
    print(file=out)
    print_table(result, out)
    print(file=out)
    for w in result.get("phases", []):
        if w.get("p99_ms_readings"):
            print(f"  {w['phase']}: per-second p99 {w['p99_ms_readings']}, max {w['max_ms_readings']}", file=out)
    busiest = max((w.get("client_cpu_pct_busiest_proc") or 0 for w in result.get("phases", [])), default=0)
    if busiest > 85:
        print(
            f"  WARNING: a load-client process used {busiest:.0f} % of a core: the clients may be the bottleneck"
            " (try --client-procs 2)",
            file=out,
        )
    else:
        print(f"  load clients: busiest process {busiest:.0f} % of a core (< 85 %: they kept up)", file=out)
    other = max((w.get("other_cpu_pct") or 0 for w in result.get("phases", [])), default=0)
    if other > 15:
        print(
            f"  WARNING: other processes used up to {other:.0f} % of a core during a phase: the machine was not quiet",
            file=out,
        )
    rec = result.get("recovery") or {}
    if rec.get("max_wait_s"):
        got = rec.get("observers_recovered_s_after_flood")
        print(
            f"  recovery: every observer steady at {rec['fps_threshold']:g}-{2 * bs.RATE_HZ - rec['fps_threshold']:g}"
            f" f/s for {rec['seconds']} s in a row: "
            + (
                f"from {got:.0f} s after the flood's end"
                if got is not None
                else f"never within {rec['sampled_until_s'] - rec['flood_end_t']:.0f} s of the flood's end"
            )
            + f" (sampled until t={rec.get('sampled_until_s')} s; after-run seconds are in --json's per_second)",
            file=out,
        )
    for label, key in (
        ("during the run", "server_stderr_odd_lines"),
        ("at shutdown", "server_stderr_odd_lines_at_shutdown"),
    ):
        se = result.get(key) or {}
        print(
            f"  server stderr {label} ({result.get('server_stderr')}): {se.get('lines_total')} lines,"
            f" {se.get('odd_lines')} odd; first distinct: {se.get('first_distinct')}",
            file=out,
        )
    if all(not (w.get("server_cpu_by_role_pct") or {}).get("core") for w in result.get("phases", [])):
        print("  (no `core` process: a one-process server's CPU is all under `supervisor`)", file=out)
    for o in result.get("odd", []):
        print(f"  ODD: {o}", file=out)
    if result.get("server_leftovers_killed"):
        print(f"  ODD: killed server processes that outlived it: {result['server_leftovers_killed']}", file=out)
    ok = all(w.get("goal_p99_le_4ms") for w in result.get("phases", []))
    print(f"  goal: tick lateness p99 <= {GOAL_P99_MS:g} ms in every phase => {'PASS' if ok else 'FAIL'}", file=out)


async def wait_quiet(max_load: float, max_wait: float) -> None:
    deadline = time.monotonic() + max_wait
    while os.getloadavg()[0] >= max_load and time.monotonic() < deadline:
        log(f"[churn] load average {os.getloadavg()[0]:.2f} >= {max_load}: waiting")
        await asyncio.sleep(15)


async def amain(args: argparse.Namespace) -> dict:
    if args.max_load:
        await wait_quiet(args.max_load, args.max_wait)
    return await run(args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--workers", type=int, default=None, metavar="N",
                    help=f"pass `--workers N` (default {DEFAULT_WORKERS} with the default command; with --server-cmd"
                    " not passed unless given)")  # fmt: skip
    ap.add_argument("--tabs", type=int, default=100)
    ap.add_argument("--observers", type=int, default=20, help="steady observer tabs (never reload nor flood)")
    ap.add_argument("--reload-rate", type=float, default=10.0, help="reloads per second in the reload phase")
    ap.add_argument("--flooders", type=int, default=5)
    ap.add_argument("--flood-rate", type=float, default=2000.0, help="slider messages per second per flooder")
    ap.add_argument("--phase-seconds", type=float, default=10.0)
    ap.add_argument("--after-seconds", type=float, default=5.0)
    ap.add_argument("--client-procs", type=int, default=1, metavar="K", help="tabs over K processes (default 1)")
    ap.add_argument(
        "--server-cmd",
        default=None,
        help="server command; {port}, {stats}, {python} substituted (default: "
        + DEFAULT_SERVER_CMD.replace("%", "%%")
        + ")",
    )
    ap.add_argument(
        "--recover-max",
        type=float,
        default=60.0,
        help="after the last phase, sample up to this long (s) until the observers recover (0: not at all)",
    )
    ap.add_argument(
        "--recovered-fps", type=float, default=50.0, help="... every observer between this and 2 x 60 - this f/s"
    )
    ap.add_argument("--recovered-seconds", type=int, default=3, help="... for this many seconds in a row")
    ap.add_argument("--slider", default="roll (rad)", help="the flooders' slider label")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--idle", type=float, default=3.0, help="wait after the server is up, before the tabs (s)")
    ap.add_argument("--start-timeout", type=float, default=60.0)
    ap.add_argument("--connect-timeout", type=float, default=60.0)
    ap.add_argument("--max-load", type=float, default=0.0, help="first wait until the 1-min load average < this")
    ap.add_argument("--max-wait", type=float, default=600.0, help="... for at most this long (s)")
    ap.add_argument("--json", action="store_true", help="the result as JSON on stdout (the report on stderr)")
    ap.add_argument("--_churn-worker", dest="churn_worker", metavar="URI", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.churn_worker:
        asyncio.run(churn_worker(args.churn_worker, args.slider, args.connect_timeout))
        return
    if args.client_procs < 1:
        ap.error("--client-procs must be >= 1")
    if args.observers + args.flooders > args.tabs:
        ap.error("--observers + --flooders must not exceed --tabs")
    try:
        result = asyncio.run(amain(args))
    except RuntimeError as e:
        log(f"bench_churn: FAILED: {e}")
        sys.exit(2)
    if args.json:
        print(json.dumps(result, indent=2, default=float))
        print_report(result, sys.stderr)
    else:
        print_report(result)


if __name__ == "__main__":
    main()
