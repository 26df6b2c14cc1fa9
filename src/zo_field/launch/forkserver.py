"""A fork server: node processes forked from one interpreter that has imported them already.

A cold node process spends about half a second of CPU importing rclpy, numpy and the
project before it creates its node, and an agent half a second more loading numba and its
compiled step; 63 of them on 2 cores spend half a minute on that alone. ``zo-launch
--fork-server`` starts this module once, with the run's environment; it imports the node
modules and loads the step (never initialising rclpy or DDS) and then, for every request,
forks a child that redirects its output to its log, leads a process group of its own (in
the launcher's session, :mod:`zo_field.launch.children`) and runs the node's ``main``.
Each node is still its own OS process with its own DDS participant, and
``/proc/PID/environ`` shows the run's environment (the server was started with it); a node
started with another environment (a start of the whole system anew leaves out the injected
faults, ``ZO_FAULT_*``) has the difference applied to ``os.environ`` before its ``main``.

Protocol (JSON lines): the launcher writes ``{"id": N, "module": M, "argv": [...], "log":
PATH}`` (and ``"env"``: variables to set, ``"unset"``: names to remove, ``"nice"``: the
child's nice value, :func:`zo_field.launch.children.set_nice`) to the server's
stdin; the server says ``{"prepared": SECONDS, "step_s": S}`` once it has imported and
loaded everything (S: of that, the compiled step; numba compiles it there on a fresh clone),
answers each request with ``{"id": N, "pid": P}`` once forked, and says
``{"pid": P, "exit": CODE}`` when a child ends (negative: killed by that signal, as
:class:`subprocess.Popen` says it). The server ends when its stdin closes, after its
children. If the launcher dies, the server gets SIGKILL (``PR_SET_PDEATHSIG``), and so do
its children.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from zo_agent.core import scalar
from zo_field.launch import children
from zo_msgs_py import convert, topics

#: What the server imports before any fork: every node's module.
NODE_MODULES = ("zo_agent.ros.node", "zo_agent.ros.realtime", "zo_field.ros.field_node",
                "zo_field.ros.hub", "zo_field.ros.realtime_hub")
#: And what a node imports only as it starts: scipy's assignment, for a scenario whose
#: start is ``assign: nearest`` (the hub and the field each parse the scenario; the import
#: took 0.37 s of CPU in each).
LAZY_MODULES = ("scipy.optimize",)


# -- the launcher's side ---------------------------------------------------------------------

class ForkedProcess:
    """A node forked by the server: the part of :class:`subprocess.Popen` the launcher uses."""

    def __init__(self, server: ForkServer, pid: int) -> None:
        self.server, self.pid = server, pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.server.exits.get(self.pid)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(0.02)
        assert self.returncode is not None
        return self.returncode


class ForkServer:
    """The launcher's handle on one server process (see the module docstring).

    Args:
        env: The run's environment (the server and every node get it).
        timeout: Seconds to wait for the server to fork a child.
        prepare_timeout: Seconds to wait for its preparation (:meth:`wait_prepared`),
            numba's compilation of the step on a fresh clone included.
        policy: The scheduling policy of the server, which every node forked from it
            inherits (:mod:`zo_field.launch.children`).
    """

    def __init__(self, env: dict[str, str], timeout: float = 30.0,
                 policy: str = children.DEFAULT_POLICY, prepare_timeout: float = 900.0) -> None:
        self.timeout, self.prepare_timeout = timeout, prepare_timeout
        #: The server's ``prepared`` message, once it has said it.
        self.prepared: dict[str, float] | None = None
        self.env = dict(env)
        self.proc = subprocess.Popen([sys.executable, "-m", "zo_field.launch.forkserver"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     env=env, text=True, bufsize=1,
                                     preexec_fn=children.setup(policy))
        self.exits: dict[int, int] = {}
        self._ended = False
        self._pids: dict[int, int] = {}
        self._next = 0
        self._lock = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            msg = json.loads(line)
            with self._lock:
                if "prepared" in msg:
                    self.prepared = {k: float(v) for k, v in msg.items()}
                elif "exit" in msg:
                    self.exits[int(msg["pid"])] = int(msg["exit"])
                else:
                    self._pids[int(msg["id"])] = int(msg["pid"])
                self._lock.notify_all()
        with self._lock:  # the server's output ended: it exited
            self._ended = True
            self._lock.notify_all()

    def wait_prepared(self) -> dict[str, float]:
        """Wait until the server has imported and loaded what it forks with; returns its
        ``prepared`` message (seconds in all, ``step_s`` of them the compiled step).

        Raises:
            RuntimeError: If the server ends or is not ready within ``prepare_timeout``.
        """
        with self._lock:
            if not self._lock.wait_for(lambda: self.prepared is not None or self._ended,
                                       self.prepare_timeout):
                raise RuntimeError(f"the fork server was not ready within "
                                   f"{self.prepare_timeout:g} s")
            if self.prepared is None:
                raise RuntimeError(f"the fork server exited with status {self.proc.wait()} "
                                   "before it was ready")
            return self.prepared

    def spawn(self, module: str, argv: list[str], log: Path,
              env: dict[str, str] | None = None, nice: int = 0) -> ForkedProcess:
        """Fork a node running ``module``'s ``main`` with ``argv``, its output to ``log``,
        at nice value ``nice`` (from the server's, 0 unless the system set another);
        ``env``: its environment, if not the server's (the child sets what differs and
        unsets what ``env`` lacks before the node starts; ``/proc/PID/environ`` still
        shows the server's).

        Raises:
            ValueError: If ``nice`` is out of :data:`children.NICE_RANGE`.
            RuntimeError: If the server is not prepared (:meth:`wait_prepared`) or does not
                answer within ``timeout`` seconds.
        """
        children.check_nice(nice)
        self.wait_prepared()
        assert self.proc.stdin is not None
        with self._lock:
            ident = self._next
            self._next += 1
        request: dict[str, Any] = {"id": ident, "module": module, "argv": argv,
                                   "log": str(log)}
        if nice:
            request["nice"] = nice
        if env is not None:
            request["env"] = {k: v for k, v in env.items() if self.env.get(k) != v}
            request["unset"] = sorted(set(self.env) - set(env))
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        with self._lock:
            if not self._lock.wait_for(lambda: ident in self._pids, self.timeout):
                raise RuntimeError(f"the fork server did not start {module} within "
                                   f"{self.timeout:g} s (exit status {self.proc.poll()})")
            return ForkedProcess(self, self._pids.pop(ident))

    def close(self) -> None:
        """End the server (after the launcher has ended every node)."""
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


# -- the server's side -----------------------------------------------------------------------

def _child(request: dict[str, Any], keep: list[int]) -> None:
    """In the forked child: become the node (never returns)."""
    code = 1
    try:
        children.own_process_group()
        children.die_with_parent()
        # Open first, then dup2 over 0–2 (the server's pipes are 0 and 1), then close the
        # rest: a close first would hand the pipes' numbers to these very files.
        log = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        for fd in {log, null, *keep} - {0, 1, 2}:
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        for name in request.get("unset", ()):
            os.environ.pop(name, None)
        os.environ.update(request.get("env", {}))
        children.set_nice(int(request.get("nice", 0)))
        main = importlib.import_module(request["module"]).main
        argv = [request["module"], *request["argv"]]
        sys.argv = argv
        code = int(main(argv) or 0)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # the node's own error: print it to its log, as Python would
        import traceback
        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _exit_code(status: int) -> int:
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


def load_message_support() -> int:
    """Before any fork: load what a node otherwise loads as it creates its endpoints, so
    that every child inherits it. That is the C type support of every ROS message and
    service class imported so far (rclpy loads a type's at its first publisher,
    subscription or service; with rosidl's own imports about 0.1 s of CPU per agent, timed
    in one agent's node creation, 0.18 s in all) and rosbags' codecs of the topics' types,
    generated at their first message. Both only load libraries and make Python code,
    nothing of DDS. Returns how many classes had their type support loaded."""
    loaded, before = 0, -1
    while loaded != before:  # a type's support imports its fields' packages, all of them
        before = loaded
        for name, module in list(sys.modules.items()):
            if not (".msg._" in name or ".srv._" in name):
                continue
            for obj in list(vars(module).values()):
                meta = type(obj)
                if (isinstance(obj, type) and obj.__module__ == name
                        and getattr(meta, "_TYPE_SUPPORT", False) is None):
                    meta.__import_type_support__()  # type: ignore[attr-defined]
                    loaded += meta._TYPE_SUPPORT is not None  # type: ignore[attr-defined]
    for type_name in topics.TOPIC_TYPES:
        convert.TYPESTORE.get_msgdef(type_name)
    return loaded


def prime_caller_lookup() -> int:
    """Before any fork: fill :mod:`inspect`'s map of source files to modules. rclpy's
    logger finds the caller of each log call with ``inspect.getframeinfo``, and the first
    such call in a process builds that map, a realpath of every module's file: 37 ms of CPU
    in a node with the fork server's 1070 modules, before its first line ("started").
    Returns how many files the map holds."""
    inspect.getmodule(inspect.currentframe())
    return len(inspect.modulesbyfile)  # type: ignore[attr-defined]


def serve(stdin: IO[str], stdout: IO[str]) -> int:
    """The server's loop (see the module docstring)."""
    t0 = time.monotonic()
    for module in NODE_MODULES + LAZY_MODULES:
        importlib.import_module(module)
    t1 = time.monotonic()
    scalar.warm_up()  # every agent forked from here has the compiled step already
    t2 = time.monotonic()
    load_message_support()
    prime_caller_lookup()
    stdout.write(json.dumps({"prepared": time.monotonic() - t0, "step_s": t2 - t1}) + "\n")
    stdout.flush()
    children: set[int] = set()
    buffer = ""
    open_input = True
    while open_input or children:
        if open_input:
            ready, _, _ = select.select([stdin], [], [], 0.05)
            if ready:
                chunk = os.read(stdin.fileno(), 65536).decode()
                if not chunk:
                    open_input = False
                buffer += chunk
                while "\n" in buffer:
                    line, buffer = buffer.split("\n", 1)
                    request = json.loads(line)
                    pid = os.fork()
                    if pid == 0:
                        _child(request, [stdin.fileno(), stdout.fileno()])
                    children.add(pid)
                    stdout.write(json.dumps({"id": request["id"], "pid": pid}) + "\n")
                    stdout.flush()
        else:
            time.sleep(0.05)
        while children:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            children.discard(pid)
            stdout.write(json.dumps({"pid": pid, "exit": _exit_code(status)}) + "\n")
            stdout.flush()
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher ends the nodes, then stdin
    sys.exit(serve(sys.stdin, sys.stdout))
