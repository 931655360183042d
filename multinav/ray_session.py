"""The Ray instance of one command, and only its processes: started, found and ended by a directory we own.

A local instance lives in ``<root>/<driver pid>/`` (``root`` = ``$MULTINAV_RAY_TEMP``, default
``/tmp/multinav-ray-<uid>``; short, since Ray's socket paths must stay under 108 bytes), with ``owner.json`` naming
the driver and the mark its instance's processes inherit in their environment. On any exit of ours (an error,
Ctrl-C, even during ``ray.init``) the marked processes ``ray.shutdown`` left behind are ended; and a driver killed
with SIGKILL, which cannot clean up, leaves a directory whose owner is gone: the next command ends that instance's
marked processes and removes the directory before starting its own instance. Processes without the mark (even one
naming the directory, such as a ``tail -f`` of its log), of other users, or of a live driver's instance are never
touched. A cluster given by ``--address`` is someone else's: we only connect to it.

Ray's private names used, because no public way exists (``tests/test_algorithm.py`` pins both):
``ray._private.services.canonicalize_bootstrap_address`` finds the cluster of the last ``ray start`` for
``--address auto``, and :data:`STARTUP_TIMEOUT` is the text of the error ``ray._private.node`` raises when the raylet
did not register in time (retried once, then one line).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from multinav.config import ConfigError
from multinav.environment import check_ray_temp
from multinav.interrupts import deferred, raise_if_interrupted, reclaimed

#: Seconds a cluster given by --address has to accept a connection and answer it as a gRPC server.
CONNECT_TIMEOUT = 5.0
#: The client connection preface of HTTP/2 (RFC 9113 §3.4) and an empty SETTINGS frame.
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
#: Seconds a process gets between SIGTERM and SIGKILL when its session ends.
TERMINATE_GRACE = 3.0
#: What ray.init raises when the raylet has not registered within Ray's own wait (30 s, fixed in ray._private.node).
STARTUP_TIMEOUT = "timed out during startup"
#: The environment variable marking every process of one local instance (see :func:`_session_processes`).
INSTANCE_VARIABLE = "MULTINAV_RAY_INSTANCE"


class RayStartError(RuntimeError):
    """The local Ray instance did not start (an overloaded machine): not bad input, exit 1 with one line."""


def temp_root() -> Path:
    """``$MULTINAV_RAY_TEMP`` (checked by :mod:`multinav.environment`), else the default; absolute, as Ray wants."""
    return Path(os.environ.get("MULTINAV_RAY_TEMP") or f"/tmp/multinav-ray-{os.getuid()}").absolute()


def local_cpus() -> int:
    """The cores this process may run on (a container's or taskset's limit, not the host's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


# ====================================================================================================== --address
def check_ray(address: str | None, local: bool = True) -> None:
    """Before anything is written: the cluster at ``address`` answers (an empty one too is checked, and refused, not
    taken as "none"), else the local instance, if ``local`` (one is started), fits its directory."""
    if address is not None:
        check_address(address)
    elif local:
        check_ray_temp(temp_root())


def check_address(address: str) -> None:
    """One-line error, within :data:`CONNECT_TIMEOUT`, if no Ray cluster answers at ``address``; checked before
    anything is written. ``ray.init`` would retry for minutes, on an address where nothing listens as well as on one
    where something else does (measured: over 200 s on a port that accepts and stays silent); Ray's GCS and Ray
    Client server speak gRPC, so a gRPC server answering a call (:func:`_grpc_request`) is what is asked of the
    address."""
    host_port = _bootstrap_address(address)
    host, _, port = host_port.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError("--address", f"expected host:port, auto or ray://host:port, got {address!r}")
    deadline = time.monotonic() + CONNECT_TIMEOUT
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT) as sock:
            sock.sendall(HTTP2_PREFACE + _grpc_request(host_port))
            status = _response_status(sock, deadline)
    except OSError as err:
        reason = "no answer" if isinstance(err, (socket.timeout, TimeoutError)) else err.strerror or str(err)
        raise ConfigError("--address", f"no Ray cluster reachable at {host_port} within {CONNECT_TIMEOUT:g} s "
                          f"({reason})") from None
    if status != HPACK_STATUS_200:
        raise ConfigError("--address", f"{host_port} answers, but not as a Ray cluster (no gRPC server there)")


#: The first byte of a response header block whose status is 200 (HPACK's static table, entry 8): what a gRPC
#: server answers to any call, an unknown method included. An HTTP/2 server or proxy that is no gRPC server answers
#: another status (a proxy seen here accepts every address and says 404, which made ray.init retry for 24 s).
HPACK_STATUS_200 = 0x88


def _grpc_request(authority: str) -> bytes:
    """An HTTP/2 HEADERS frame (stream 1) of a gRPC call, HPACK literals without Huffman coding, then its DATA frame
    (an empty message, end of stream)."""
    def integer(value: int, prefix_bits: int) -> bytes:  # HPACK's integer: a prefix, then 7 bits a byte
        limit = (1 << prefix_bits) - 1
        if value < limit:
            return bytes([value])
        out, value = [limit], value - limit
        while value >= 128:
            out, value = out + [value & 127 | 128], value >> 7
        return bytes(out + [value])

    def literal(index: int, value: str) -> bytes:  # a literal header field without indexing, name from the table
        return integer(index, 4) + integer(len(value.encode()), 7) + value.encode()

    block = (bytes([0x83, 0x86])  # :method POST, :scheme http
             + literal(4, "/ray.rpc.NodeInfoGcsService/GetClusterId") + literal(1, authority)
             + literal(31, "application/grpc") + b"\x00\x02te\x08trailers")
    headers = len(block).to_bytes(3, "big") + bytes([1, 4]) + (1).to_bytes(4, "big") + block  # END_HEADERS
    data = (5).to_bytes(3, "big") + bytes([0, 1]) + (1).to_bytes(4, "big") + bytes(5)  # END_STREAM
    return headers + data


def _response_status(sock: socket.socket, deadline: float) -> int | None:
    """The first byte of the server's response header block on stream 1, or None if it ends the connection or the
    stream first (frames: 9-byte header, then the payload)."""
    def read(n: int) -> bytes:
        out = b""
        while len(out) < n:
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = sock.recv(n - len(out))
            if not chunk:
                return b""
            out += chunk
        return out

    first = True
    while True:
        header = read(9)
        if len(header) < 9 or (first and header[3] != 4):  # an HTTP/2 server's first frame is SETTINGS
            return None
        first = False
        length, kind, flags, stream = int.from_bytes(header[:3], "big"), header[3], header[4], \
            int.from_bytes(header[5:9], "big") & 0x7FFFFFFF
        payload = read(length) if length else b""
        if len(payload) < length or kind == 7 or (kind == 3 and stream == 1):  # GOAWAY, RST_STREAM
            return None
        if kind == 1 and stream == 1:  # HEADERS: skip the padding length and priority fields if flagged
            skip = (1 if flags & 0x8 else 0) + (5 if flags & 0x20 else 0)
            return payload[skip] if len(payload) > skip else None


def _bootstrap_address(address: str) -> str:
    if address.startswith("ray://"):
        return address[len("ray://"):]
    if address == "auto":  # the cluster of the last `ray start` on this machine (or $RAY_ADDRESS), as Ray finds it
        from ray._private.services import canonicalize_bootstrap_address

        try:
            found = canonicalize_bootstrap_address(address)
        except ConnectionError as err:
            raise ConfigError("--address", f"auto: {err}".splitlines()[0]) from None
        if found is None:
            raise ConfigError("--address", "auto: no running Ray cluster found on this machine (ray start --head)")
        return found
    return address


# ====================================================================================================== sessions
@contextmanager
def ray_session(address: str | None) -> Iterator[None]:
    """Ray for the duration of the block: the cluster at ``address``, or a local instance on this machine's cores
    (see the module docstring). If Ray is already initialised (a test's fixture, a user's script), that instance
    is used and left alone.

    The whole session, the block included, is a :func:`multinav.interrupts.deferred` region: a Ctrl-C during
    ``ray.init`` lets it finish and is raised right after, one inside the block waits for the block's safe points
    (Tune's loop has one per step, see :mod:`multinav.runs`), and the end of Ray's processes is never cut short by
    one. A KeyboardInterrupt raised at an arbitrary line of Ray's code could be lost there (see
    :mod:`multinav.interrupts`), or leave the session directory without its clean-up."""
    import ray

    with deferred():
        if ray.is_initialized():
            yield
            return
        if address:
            try:
                with reclaimed():  # SIGTERM and SIGHUP stay ours (multinav.interrupts)
                    # The cluster's own resources and dashboard settings; Ray's INFO lines are not the command's.
                    ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
            except ConnectionError as err:  # reachable, but no Ray cluster answered
                raise ConfigError("--address", str(err).splitlines()[0]) from None
            try:
                raise_if_interrupted()
                yield
            finally:
                ray.shutdown()
            return
        check_ray_temp(temp_root())
        session = temp_root() / str(os.getpid())
        try:
            clean_stale_sessions()
            _start_local(session)
            raise_if_interrupted()
            yield
        finally:
            try:
                if ray.is_initialized():
                    ray.shutdown()
            finally:
                end_session(session)


def _start_local(session: Path) -> None:
    """``ray.init`` of a local instance in ``session``. Ray waits a fixed 30 s for its raylet, which a machine
    overloaded for a moment can exceed (seen at load averages of 10 on 2 cores): then the instance is ended and
    started once more, said on stderr; a second timeout is a :class:`RayStartError`."""
    import ray

    started = _start_time(os.getpid())
    instance = f"{session}@{started}"
    for attempt in (1, 2):
        session.mkdir(parents=True, exist_ok=True)
        (session / "owner.json").write_text(json.dumps({"pid": os.getpid(), "started": started,
                                                        "instance": instance}))
        try:
            with _marked(instance), reclaimed():  # SIGTERM and SIGHUP stay ours (multinav.interrupts)
                ray.init(num_cpus=local_cpus(), include_dashboard=False, log_to_driver=False, _temp_dir=str(session),
                         logging_level=logging.WARNING)  # not its "Started a local Ray instance": ours are the lines
            return
        except Exception as err:  # Ray raises a bare Exception for it
            if STARTUP_TIMEOUT not in str(err):
                raise
            if ray.is_initialized():
                ray.shutdown()
            end_session(session)
        if attempt == 1:
            print("notice: Ray's local instance did not start within Ray's 30 s (an overloaded machine?); "
                  "starting it once more", file=sys.stderr)
    raise RayStartError("Ray's local instance did not start, twice, within Ray's 30 s wait for its raylet: the "
                        "machine is overloaded; run the command again when it is not")


@contextmanager
def _marked(instance: str) -> Iterator[None]:
    """Processes started in the block (Ray's, and the workers they start) inherit :data:`INSTANCE_VARIABLE`; this
    process keeps no trace of it, so that what it starts later is not taken for Ray's."""
    before = os.environ.get(INSTANCE_VARIABLE)
    os.environ[INSTANCE_VARIABLE] = instance
    try:
        yield
    finally:
        if before is None:
            del os.environ[INSTANCE_VARIABLE]
        else:
            os.environ[INSTANCE_VARIABLE] = before


def end_session(session: Path) -> None:
    """End every process that the instance of ``session`` started, if any is still running, and remove the
    directory."""
    import psutil

    procs = _session_processes(session)
    for proc in procs:
        try:
            proc.terminate()
        except psutil.NoSuchProcess:
            pass
    _, alive = psutil.wait_procs(procs, timeout=TERMINATE_GRACE)
    for proc in alive:
        try:
            proc.kill()
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(alive, timeout=TERMINATE_GRACE)
    shutil.rmtree(session, ignore_errors=True)


def clean_stale_sessions() -> list[Path]:
    """End the sessions of drivers that are gone (killed before they could clean up); returns their directories."""
    root = temp_root()
    stale = [path for path in sorted(root.iterdir()) if path.is_dir() and not _owner_alive(path)] \
        if root.is_dir() else []
    for path in stale:
        end_session(path)
    return stale


def _owner_alive(session: Path) -> bool:
    try:
        owner = json.loads((session / "owner.json").read_text())
        pid, started = int(owner["pid"]), owner["started"]
    except (OSError, ValueError, KeyError, TypeError):
        # Written right after mkdir: without it, the directory's name is the driver's pid.
        if not session.name.isdigit():
            return True  # not a session of ours: leave it
        pid, started = int(session.name), None
        if time.time() - session.stat().st_mtime < 60:
            return True  # a driver may be between mkdir and writing owner.json
    current = _start_time(pid)
    # A pid is reused by later processes: the owner is alive only if its start time is the recorded one.
    return current is not None and (started is None or abs(current - started) < 1e-3)


def _start_time(pid: int) -> float | None:
    import psutil

    try:
        return psutil.Process(pid).create_time()
    except psutil.Error:
        return None


def _session_processes(session: Path) -> list:
    """The processes that the instance of ``session`` started and that still run: those of our user whose
    environment carries the instance's mark (``owner.json``'s ``instance``: the directory and its driver's start time,
    so never a later driver's). A command line naming the directory proves nothing (a ``tail -f`` of its log; Ray's
    workers rename theirs), and a list of pids written after ``ray.init`` would miss what a driver killed during it
    had started."""
    import psutil

    try:
        instance = json.loads((session / "owner.json").read_text())["instance"]
    except (OSError, ValueError, KeyError, TypeError):
        return []  # owner.json is written before Ray starts: without it, nothing was started
    found = []
    for proc in psutil.process_iter(["pid", "uids"]):
        if proc.info["pid"] == os.getpid() or proc.info["uids"] is None or proc.info["uids"].real != os.getuid():
            continue
        try:
            if proc.environ().get(INSTANCE_VARIABLE) == instance:
                found.append(proc)
        except psutil.Error:  # ended meanwhile, or a process whose environment is not ours to read
            continue
    return found
