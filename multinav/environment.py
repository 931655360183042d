"""The environment variables multinav reads, checked before a command runs as its flags are: a bad value is one
line ``error: <VARIABLE>: <what>``, exit 2, nothing written (:func:`check_environment`; ``python -m multinav`` calls
it first).

==========================  ====================================================================================
``MULTINAV_RAY_TEMP``        root of the local Ray instances (:mod:`multinav.ray_session`; default
                             ``/tmp/multinav-ray-<uid>``); its socket paths must fit :func:`check_ray_temp`
``MULTINAV_CACHE``           where the C++ kernels are built (:mod:`multinav.rllib.per_state`; default
                             ``~/.cache/multinav``)
``MULTINAV_PER_STATE``       ``torch``: the deep level's nets on torch's ops, not the C++ kernels
``CXX``                      the kernels' C++ compiler: one program on ``PATH`` (default ``c++``, ``g++``,
                             ``clang++``)
``MULTINAV_KERNEL_TARGET``   the kernels' ``-march``: a value the compiler accepts (default: this CPU's x86-64
                             level)
==========================  ====================================================================================

A relative path is made absolute, against the working directory, in ``os.environ`` itself, as ``--out`` is taken
relative to it: Ray's workers and the kernels' build then read the same directory whatever their own working
directory. A path set to the empty string is refused (it would mean the working directory, where an unset one means
the default); ``CXX`` and ``MULTINAV_PER_STATE`` set empty mean unset, as other tools read ``CXX``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from multinav.config import ConfigError, check, check_writable_dir

PATHS = {"MULTINAV_RAY_TEMP": "the default /tmp/multinav-ray-<uid>", "MULTINAV_CACHE": "the default ~/.cache/multinav"}
#: The longest socket Ray makes in a session: ``<root>/<pid>/session_<date 26>_<pid>/sockets/plasma_store``.
_SOCKET_TAIL = "/{pid}/session_" + "0" * 26 + "_{pid}/sockets/plasma_store"
#: AF_UNIX's path limit on Linux (108 bytes with the terminating NUL), as Ray checks it.
SOCKET_PATH_LIMIT = 107


def check_environment() -> None:
    for name, default in PATHS.items():
        value = os.environ.get(name)
        if value is None:
            continue
        check(value != "", name, f"must not be empty (a path; unset it for {default})")
        os.environ[name] = str(Path(value).expanduser().absolute())
        check_writable_dir(os.environ[name], name)
    per_state = os.environ.get("MULTINAV_PER_STATE", "")
    check(per_state in ("", "torch"), "MULTINAV_PER_STATE",
          f"expected torch (torch's ops) or unset (the C++ kernels), got {per_state!r}")
    if os.environ.get("CXX"):
        check(shutil.which(os.environ["CXX"]) is not None, "CXX", f"{os.environ['CXX']!r} is not a program on "
              "PATH (it is run as one program, without arguments)")
    if os.environ.get("MULTINAV_KERNEL_TARGET") is not None:
        _check_target(os.environ["MULTINAV_KERNEL_TARGET"])


def compiler() -> str | None:
    """The C++ compiler of the kernels: ``$CXX``, else the first of c++, g++, clang++ on PATH."""
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _check_target(value: str) -> None:
    """A target the compiler refuses would fail the build and leave the deep level on torch's ops, said only in a
    warning: asked of the compiler on an empty file (≈ 0.1 s). Without a compiler the target is never used."""
    check(value != "" and not value.startswith("-"), "MULTINAV_KERNEL_TARGET",
          f"expected a -march value such as x86-64-v3, got {value!r}")
    cxx = compiler()
    if cxx is None:
        return
    done = subprocess.run([cxx, f"-march={value}", "-x", "c++", "-fsyntax-only", "-"], input="",
                          capture_output=True, text=True)
    check(done.returncode == 0, "MULTINAV_KERNEL_TARGET", f"{Path(cxx).name} refuses -march={value} "
          "(e.g. x86-64, x86-64-v2, x86-64-v3, x86-64-v4, native)")


def check_ray_temp(root: Path) -> None:
    """Ray refuses a socket path over AF_UNIX's limit only once its instance is half started: checked before,
    for the driver's pid (the session's directory and Ray's own name hold it)."""
    longest = str(root) + _SOCKET_TAIL.format(pid=os.getpid())
    if len(longest.encode()) > SOCKET_PATH_LIMIT:
        raise ConfigError("MULTINAV_RAY_TEMP", f"{root} is too long by {len(longest.encode()) - SOCKET_PATH_LIMIT} "
                          f"bytes: Ray's socket paths under it ({longest}) must fit in {SOCKET_PATH_LIMIT} bytes")
