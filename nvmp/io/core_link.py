"""The link between the real-time core process and its web workers, over ZeroMQ (pyzmq).

One link address names two ZeroMQ endpoints (`endpoints`): the core's ROUTER for calls (a worker
asks, the core answers: every GUI action of a tab is one call, STOP included) and the core's PUB
for frames (one message per worker per tick, topic = the worker's index). `ipc://` on one
machine (the default of `nvmp serve --workers`, in a private directory), `tcp://` to web workers
on other machines. Why ZeroMQ and not our own protocol or shared memory: bench/bench_transport.py
(docs/performance.md); it works across machines unchanged, and its queues are bounded: a worker
that stops reading loses its own frames at `FRAME_QUEUE` and never slows the core.

Messages are pickles read by `loads`, which refuses every class but plain data, numpy arrays
and the dataclasses named in `ALLOWED` (Python's "restricting globals"): a peer that can reach
the link can send bad values (the core checks them as it checks a tab's), never code.
"""

from __future__ import annotations

import io
import itertools
import pickle
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zmq

# A worker's frames queued in the core at most (2 s at 60 Hz); past it that worker's oldest go.
FRAME_QUEUE = 120
# The largest call a worker may send: a ride of the largest upload (32 MB of 16-bit frames) as
# float64 frames is ~134 MB. A peer's bigger message is dropped by ZeroMQ, unread.
MAX_CALL_BYTES = 160 * 1024 * 1024
CALL_TIMEOUT_S = 2.0  # a call the core does not answer within this fails (the tab is told)
MAX_POSTED = 256  # posts awaiting an answer at most (one per frame: ~4 s of them)

ALLOWED = {
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "complex"),
    ("nvmp.sim.session", "Settings"),
    ("nvmp.sim.park", "Phase"),
    ("nvmp.sim.sources", "MachineState"),
    ("nvmp.sim.session_view", "SessionView"),
    ("nvmp.sim.session_view", "PlaybackView"),
    ("nvmp.sim.session_view", "StickView"),
    ("nvmp.sim.session_view", "FrameRows"),
    ("nvmp.sim.playback", "Playback"),
    ("nvmp.core.scene_pose", "ScenePose"),
    ("nvmp.formats.joystick_device", "DeviceInfo"),
    ("nvmp.formats.joystick_device", "DeviceState"),
    ("nvmp.formats.joystick_mapping", "Mapping"),
    ("nvmp.formats.joystick_mapping", "AxisMap"),
}


class LinkError(RuntimeError):
    """The core did not answer, or answered that the call failed for a reason not the caller's."""


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> object:
        if (module, name) not in ALLOWED:
            raise pickle.UnpicklingError(f"the link does not carry {module}.{name}")
        return super().find_class(module, name)


def dumps(obj: object) -> bytes:
    return pickle.dumps(obj, protocol=5)


def loads(data: bytes) -> object:
    """A message back as objects; anything but plain data and the ALLOWED classes is refused."""
    return _Unpickler(io.BytesIO(data)).load()


def endpoints(link: str) -> tuple[str, str]:
    """The (calls, frames) ZeroMQ endpoints of a link address: tcp://host:port uses port and
    port + 1; ipc://path uses path.calls and path.frames."""
    if link.startswith("tcp://"):
        host, _, port = link[len("tcp://") :].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65535:
            raise ValueError(f"a tcp link is tcp://HOST:PORT, not {link!r}")
        return f"tcp://{host}:{port}", f"tcp://{host}:{int(port) + 1}"
    if link.startswith("ipc://") and len(link) > len("ipc://"):
        return f"{link}.calls", f"{link}.frames"
    raise ValueError(f"a link address is tcp://HOST:PORT or ipc:///PATH, not {link!r}")


# Errors a call may raise back in the worker as themselves; anything else arrives as LinkError.
_ERRORS: dict[str, type[Exception]] = {"ValueError": ValueError, "KeyError": KeyError, "LookupError": LookupError}


@dataclass
class Call:
    """One request from a worker: `target` names what is called (a session id, "core", ...)."""

    worker: int
    target: object
    method: str
    args: tuple


class CoreLink:
    """The core's side: answers calls on its own thread, publishes frames from the tick's."""

    def __init__(self, link: str, handle: Callable[[Call], object]) -> None:
        calls, frames = endpoints(link)
        self._context = zmq.Context()
        self._router = self._context.socket(zmq.ROUTER)
        self._router.setsockopt(zmq.LINGER, 0)
        self._router.setsockopt(zmq.MAXMSGSIZE, MAX_CALL_BYTES)
        self._router.bind(calls)
        self._pub = self._context.socket(zmq.PUB)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._pub.setsockopt(zmq.SNDHWM, FRAME_QUEUE)
        self._pub.bind(frames)
        self._handle = handle
        self._pub_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="nvmp-core-link", daemon=True)
        self._thread.start()

    def publish(self, worker: int, message: object) -> None:
        """One message to one worker (dropped, not queued, past FRAME_QUEUE for a slow worker)."""
        with self._pub_lock:
            try:
                self._pub.send_multipart([b"%d" % worker, dumps(message)], flags=zmq.NOBLOCK)
            except zmq.Again:
                pass

    def _serve(self) -> None:
        poller = zmq.Poller()
        poller.register(self._router, zmq.POLLIN)
        while not self._stop.is_set():
            if not poller.poll(100):
                continue
            try:
                peer, request_id, payload = self._router.recv_multipart(zmq.NOBLOCK)
            except (zmq.Again, ValueError):
                continue  # a malformed message (wrong part count): nothing to answer
            except zmq.ZMQError:
                break
            self._router.send_multipart([peer, request_id, dumps(self._answer(payload))])

    def _answer(self, payload: bytes) -> tuple:
        try:
            worker, target, method, args = loads(payload)
            return ("ok", self._handle(Call(int(worker), target, str(method), tuple(args))))
        except Exception as exc:  # the caller's bad request, or a bug: told to that caller only
            kind = type(exc).__name__
            return ("error", kind if kind in _ERRORS else "LinkError", str(exc))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._router.close()
        self._pub.close()
        self._context.term()


class WorkerLink:
    """A web worker's side: `call` from any thread (one at a time), `frames` on the reader's."""

    def __init__(self, link: str, worker: int) -> None:
        calls, frames = endpoints(link)
        self.worker = worker
        self._context = zmq.Context()
        self._dealer = self._context.socket(zmq.DEALER)
        self._dealer.setsockopt(zmq.LINGER, 0)
        self._dealer.connect(calls)
        self._sub = self._context.socket(zmq.SUB)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._sub.setsockopt(zmq.RCVHWM, FRAME_QUEUE)
        self._sub.setsockopt(zmq.SUBSCRIBE, b"%d" % worker)
        self._sub.connect(frames)
        # STOP's own socket: it never waits behind another tab's call for the shared one.
        self._urgent = self._context.socket(zmq.DEALER)
        self._urgent.setsockopt(zmq.LINGER, 0)
        self._urgent.connect(calls)
        # Posts: calls whose answers are taken by the frame reader (`frame`), so the tabs' inputs
        # never wait for the core on any thread (the reader posts them once per frame).
        self._post = self._context.socket(zmq.DEALER)
        self._post.setsockopt(zmq.LINGER, 0)
        self._post.connect(calls)
        self._posted: dict[bytes, Callable[[object], None]] = {}
        self._poller = zmq.Poller()
        self._poller.register(self._sub, zmq.POLLIN)
        self._poller.register(self._post, zmq.POLLIN)
        self._call_lock = threading.Lock()
        self._urgent_lock = threading.Lock()
        self._ids = itertools.count(1)

    def call(self, target: object, method: str, *args: object, timeout: float = CALL_TIMEOUT_S) -> object:
        """Ask the core and wait for its answer; its ValueError/KeyError arrive as themselves."""
        with self._call_lock:
            return self._ask(self._dealer, target, method, args, timeout)

    def call_now(self, target: object, method: str, *args: object, timeout: float = CALL_TIMEOUT_S) -> object:
        """`call` on a socket of its own (STOP): not queued behind a call another thread is making."""
        with self._urgent_lock:
            return self._ask(self._urgent, target, method, args, timeout)

    def _ask(self, socket: zmq.Socket, target: object, method: str, args: tuple, timeout: float) -> object:
        request = b"%d" % next(self._ids)
        socket.send_multipart([request, dumps((self.worker, target, method, args))])
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not socket.poll(int(left * 1000) + 1):
                # The answer may still come: it is told apart by its id and dropped then.
                raise LinkError(f"the real-time core did not answer {method} within {timeout:g} s")
            answer_id, payload = socket.recv_multipart()
            if answer_id == request:
                break
        answer = loads(payload)
        if answer[0] == "ok":
            return answer[1]
        raise _ERRORS.get(answer[1], LinkError)(answer[2])

    def post(self, target: object, method: str, *args: object, on_answer: Callable[[object], None]) -> None:
        """Send a call without waiting: `on_answer(result)` runs in `frame` when it comes (reader
        thread only; an error answer is printed, a call never answered is forgotten)."""
        request = b"%d" % next(self._ids)
        if len(self._posted) >= MAX_POSTED:  # the core is gone or far behind: forget the oldest
            self._posted.pop(next(iter(self._posted)))
        self._posted[request] = on_answer
        self._post.send_multipart([request, dumps((self.worker, target, method, args))])

    def frame(self, timeout: float) -> object | None:
        """The next frame message, or None after `timeout` s; answers to posts that arrived
        meanwhile are handed to their callbacks first (reader thread only)."""
        events = dict(self._poller.poll(int(timeout * 1000)))
        if self._post in events:
            self._answers()
        if self._sub not in events:
            return None
        _topic, payload = self._sub.recv_multipart()
        return loads(payload)

    def _answers(self) -> None:
        while True:
            try:
                request, payload = self._post.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            callback = self._posted.pop(request, None)
            answer = loads(payload)
            if answer[0] != "ok":
                print(f"nvmp web: the core refused a post: {answer[1]}: {answer[2]}", file=sys.stderr)
            elif callback is not None:
                callback(answer[1])

    def close(self) -> None:
        self._post.close()
        self._urgent.close()
        self._dealer.close()
        self._sub.close()
        self._context.term()
