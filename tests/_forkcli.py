"""``python -m flockgp.run ...`` for the tests, without paying the interpreter's start-up and
torch's import at every call.

A run of the CLI spends most of its time importing torch, gpytorch and Hydra (about 4 s of a
5 s refusal on 2 cores). A *fork server* imports :mod:`flockgp.run` once, in a process of its
own that runs nothing else, and forks a child per call. The child is a copy of an interpreter
that has just imported the CLI; it takes the call's working directory, environment, argv and
standard streams, puts the working directory first on ``sys.path`` (as ``python -m`` does),
runs the module as ``__main__`` (:func:`runpy.run_module`, as ``python -m`` does), and exits as
an interpreter does: non-daemon threads joined, atexit handlers run, streams flushed, the exit
status that of ``SystemExit``, or 1 with the traceback on stderr. So a forked call sees what a
fresh process sees, but for what a module reads from the environment *at import*, which the
server did once (flockgp itself reads the environment only at run time).

:func:`cli` returns the :class:`subprocess.CompletedProcess` that ``subprocess.run`` would, and
raises :class:`subprocess.TimeoutExpired` past its timeout, having killed the call's process
group. ``fresh=True`` runs a real ``python -m flockgp.run`` instead: a few tests keep it, so
that the entry point itself stays tested.

Run as a script, this file is the server: it reads one JSON request per line on stdin and
answers each with one JSON line, ``{"code": int, "timed_out": bool}``.
"""

from __future__ import annotations

import atexit
import json
import os
import queue
import runpy
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

#: servers per test process: the corpus runs two calls at once
SERVERS = 2


# ------------------------------------------------------------------ the server (its own process)
def _exit_code(code) -> int:
    """The status an interpreter exits with on ``SystemExit(code)`` (a non-integer code is
    printed to stderr, and the status is 1)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _child(request: dict) -> None:
    """Run one call in this (forked) process and exit; never returns."""
    code = 1
    try:
        os.setpgid(0, 0)  # its own group: a timeout kills it and whatever it started
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        fds = [os.open(os.devnull, os.O_RDONLY)]
        fds += [os.open(request[k], os.O_WRONLY | os.O_CREAT | os.O_TRUNC) for k in ("out", "err")]
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115 - the process's own streams
        sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)  # noqa: SIM115
        sys.path[0] = os.getcwd()  # python -m puts the working directory first
        sys.argv = ["-m", *request["args"]]  # run_module sets argv[0] to the module's file
        try:
            runpy.run_module("flockgp.run", run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:
            code = _exit_code(exc.code)
        except BaseException:  # noqa: BLE001 - as the interpreter reports an uncaught one
            traceback.print_exc()
            code = 1
        threading._shutdown()  # an interpreter joins its non-daemon threads at exit
        atexit._run_exitfuncs()
    except BaseException:  # noqa: BLE001 - the set-up itself failed: say so, exit 1
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001, S110 - a closed stream: nothing to flush
                pass
        os._exit(code)


def _wait(pid: int, timeout: float) -> tuple[int, bool]:
    """The child's return code (negative for a signal, as subprocess gives), and whether it
    ran past ``timeout`` seconds and was killed with its process group."""
    deadline = time.monotonic() + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status), False
        if time.monotonic() > deadline:
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            _, status = os.waitpid(pid, 0)
            return os.waitstatus_to_exitcode(status), True
        time.sleep(0.005)


def serve() -> None:
    """Import the CLI, then fork one child per request line on stdin."""
    import flockgp.cli.app  # noqa: F401 - what every call imports (flockgp.run is run as __main__)

    answers = sys.stdout
    for line in sys.stdin:
        request = json.loads(line)
        answers.flush()
        pid = os.fork()
        if pid == 0:
            _child(request)
        code, timed_out = _wait(pid, request["timeout"])
        answers.write(json.dumps({"code": code, "timed_out": timed_out}) + "\n")
        answers.flush()


# ------------------------------------------------------------------ the client (the test process)
class _Server:
    def __init__(self):
        self.proc = subprocess.Popen(
            [sys.executable, __file__],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )

    def call(self, request: dict) -> dict:
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the fork server died (exit {self.proc.wait()})")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=10)


_free: queue.Queue[_Server] = queue.Queue()
_made: list[_Server] = []
_lock = threading.Lock()


def _server() -> _Server:
    with _lock:
        if _free.empty() and len(_made) < SERVERS:
            _made.append(_Server())
            _free.put(_made[-1])
    return _free.get()


@atexit.register
def _close_all() -> None:
    for server in _made:
        try:
            server.close()
        except Exception:  # noqa: BLE001, S110 - at exit: nothing more to do
            pass


def cli(
    cwd,
    *args,
    env: dict | None = None,
    timeout: float = 300,
    fresh: bool = False,
) -> subprocess.CompletedProcess:
    """``python -m flockgp.run *args`` in ``cwd``, as ``subprocess.run(..., capture_output=True,
    text=True)`` would give it.

    Args:
        cwd: the working directory of the call.
        args: its command-line arguments (``str`` of each is taken).
        env: the call's whole environment (default: this process's, as subprocess's).
        timeout: seconds before the call's process group is killed and
            :class:`subprocess.TimeoutExpired` raised.
        fresh: a real ``python -m flockgp.run`` process rather than a fork of the server.

    Returns:
        The call's return code, stdout and stderr.
    """
    argv = [sys.executable, "-m", "flockgp.run", *map(str, args)]
    env = dict(os.environ if env is None else env)
    if fresh:
        return subprocess.run(
            argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
        )
    with tempfile.TemporaryDirectory(prefix="forkcli-") as streams:
        out, err = Path(streams, "stdout"), Path(streams, "stderr")
        request = {"args": argv[3:], "cwd": str(Path(cwd).resolve()), "env": env}
        request |= {"out": str(out), "err": str(err), "timeout": timeout}
        server = _server()
        try:
            answer = server.call(request)
        except (BrokenPipeError, RuntimeError):  # a dead server is replaced, once
            with _lock:
                _made.remove(server)
                _made.append(server := _Server())
            answer = server.call(request)
        finally:
            _free.put(server)
        stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
    if answer["timed_out"]:
        raise subprocess.TimeoutExpired(argv, timeout, stdout, stderr)
    return subprocess.CompletedProcess(argv, answer["code"], stdout, stderr)


if __name__ == "__main__":
    sys.path[0] = os.getcwd()  # not this file's folder: a call's cwd takes the place
    serve()
