"""Stopping a training run cleanly: signals, and collector workers that die or hang.

Two pieces, both used by :class:`velcro_rl.train.Trainer`:

* :class:`GracefulStop` turns the first SIGINT (Ctrl-C) or SIGTERM (``kill``, a scheduler's
  pre-emption, a signal to the whole process group) into a request to stop after the current
  iteration, with a final checkpoint; the run then exits with ``128 + signal`` (130 / 143). A
  second signal exits at once and says which checkpoint was kept.
* :class:`CollectorWatchdog` watches the asynchronous collector's worker processes from a thread.
  When a worker dies (``kill -9``, a crash, the OOM killer) or the main thread has waited on the
  collector longer than a timeout, it interrupts that wait with :class:`CollectorFailure` (through
  SIGUSR1, since a blocked pipe read cannot be interrupted otherwise), so the run checkpoints and
  stops instead of hanging in TorchRL's weight-sync handshake forever.

Collector workers ignore SIGINT and SIGTERM (:func:`ignore_stop_signals`): a signal to the process
group then reaches the main process alone in effect, which stops the workers itself.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence

log = logging.getLogger("velcro_rl.train")

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_INTERRUPT_SIGNAL = signal.SIGUSR1


def exit_status(signum: int | None) -> int:
    """The shell's convention for a process stopped by ``signum``: ``128 + signum`` (0 if None)."""
    return 0 if signum is None else 128 + int(signum)


STANDARD_START_METHODS = ("fork", "spawn", "forkserver")


def use_standard_start_method() -> str | None:
    """Make this process start its children with a standard multiprocessing method.

    Inside a joblib (loky) worker, as under ``hydra/launcher=joblib``, the default start method is
    "loky", and TorchRL would start its collector and env workers with loky's Popen, which cannot start
    a plain ``Process`` (``'_ProcessNoWarn' object has no attribute 'env'``). Such a process switches
    to "spawn" (TorchRL's own default); elsewhere nothing changes. Returns the method now in force.
    """
    import multiprocessing

    method = multiprocessing.get_start_method(allow_none=True)
    if method is not None and method not in STANDARD_START_METHODS:
        log.info("multiprocessing start method %r (a launcher's worker): children start with 'spawn'", method)
        multiprocessing.set_start_method("spawn", force=True)
        method = "spawn"
    return method


def ignore_stop_signals() -> None:
    """In a worker process: leave SIGINT / SIGTERM to the main process (which stops the workers)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


class GracefulStop:
    """Context manager: SIGINT / SIGTERM request a stop; a second one exits immediately.

    Args:
        on_request: called (in the main thread, from the handler) with the signal number the first
            time; it should only set a flag that the training loop checks.
        describe_kept: returns a sentence about what survives an immediate exit (e.g. the last
            checkpoint); printed on the second signal.

    Attributes:
        signum: the first signal received, or None.

    Installs nothing outside the main thread (Python only delivers signals there).
    """

    def __init__(self, on_request: Callable[[int], None], describe_kept: Callable[[], str] = lambda: ""):
        self.on_request = on_request
        self.describe_kept = describe_kept
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> "GracefulStop":
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if self.signum is None:
            self.signum = signum
            log.warning("%s: stopping after this iteration with a final checkpoint (send it again to exit at once)",
                        name)
            self.on_request(signum)
            return
        kept = self.describe_kept()
        # os.write: no buffered I/O (or logging locks) inside a signal handler that exits.
        os.write(2, f"\n{name} again: exiting now without a final checkpoint. {kept}\n".encode())
        os._exit(exit_status(signum))


class CollectorFailure(RuntimeError):
    """A collector worker died or stopped answering; raised in the main thread by the watchdog."""


class CollectorWatchdog:
    """Interrupts the main thread's collector calls when a worker dies or hangs.

    Wrap every blocking collector call in :meth:`waiting`. A watcher thread polls the worker
    processes every ``poll_s`` seconds; if one is dead, or the current wait has lasted more than its
    timeout, it records the reason and sends SIGUSR1 to this process; the handler raises
    :class:`CollectorFailure` in the main thread, but only inside :meth:`waiting` (anywhere else the
    failure is raised on entering the next :meth:`waiting`).

    Args:
        processes: returns the worker ``multiprocessing.Process`` objects (may change over time).
        timeout_s: longest wait for one collector call before the worker is declared hung.
        first_timeout_s: the same for the first call (the worker builds its environment and may
            compile the kernels then).
        poll_s: how often the watcher looks.
    """

    def __init__(self, processes: Callable[[], Sequence], timeout_s: float = 60.0,
                 first_timeout_s: float = 300.0, poll_s: float = 1.0):
        if timeout_s <= 0 or first_timeout_s <= 0 or poll_s <= 0:
            raise ValueError("CollectorWatchdog: timeouts and poll_s must be positive")
        self.processes = processes
        self.timeout_s = float(timeout_s)
        self.first_timeout_s = float(first_timeout_s)
        self.poll_s = float(poll_s)
        self.failure: str | None = None
        self._wait_since: float | None = None
        self._wait_what = ""
        self._waits = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._previous_handler = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "CollectorWatchdog":
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("CollectorWatchdog must be started from the main thread")
        self._previous_handler = signal.signal(_INTERRUPT_SIGNAL, self._interrupt)
        self._thread = threading.Thread(target=self._watch, name="collector-watchdog", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._previous_handler is not None:
            signal.signal(_INTERRUPT_SIGNAL, self._previous_handler)
            self._previous_handler = None

    def __enter__(self) -> "CollectorWatchdog":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ main-thread side
    @contextlib.contextmanager
    def waiting(self, what: str) -> Iterator[None]:
        """Mark a blocking collector call (``what`` names it in the error)."""
        if self.failure is not None:
            raise CollectorFailure(self.failure)
        self._wait_what = what
        self._wait_since = time.monotonic()
        try:
            yield
        except CollectorFailure:
            raise
        except Exception as err:
            # TorchRL notices a dead worker itself, sometimes before the watcher's next poll, and raises
            # its own RuntimeError ("At least one process failed"): the same failure, so the run still
            # stops with a checkpoint and the watchdog's message.
            reason = self.failure or self.check()
            if reason is None:
                raise
            self.failure = reason
            raise CollectorFailure(reason) from err
        finally:
            self._wait_since = None
            self._waits += 1
        if self.failure is not None:
            raise CollectorFailure(self.failure)

    def _interrupt(self, signum, frame) -> None:
        if self._wait_since is not None and self.failure is not None:
            self._wait_since = None
            raise CollectorFailure(self.failure)

    # ------------------------------------------------------------------ watcher thread
    def check(self) -> str | None:
        """The reason the collector is unusable now, or None."""
        for i, proc in enumerate(self.processes() or ()):
            try:
                alive = proc.is_alive()
            except ValueError:  # a closed Process object: shut down on purpose
                continue
            if not alive:
                return (f"collector worker {i} (pid {proc.pid}) exited with code {proc.exitcode}"
                        + (" (killed by a signal)" if proc.exitcode is not None and proc.exitcode < 0 else ""))
        since = self._wait_since
        if since is not None:
            limit = self.first_timeout_s if self._waits == 0 else self.timeout_s
            waited = time.monotonic() - since
            if waited > limit:
                return f"no answer from the collector for {waited:.0f} s while {self._wait_what} (limit {limit:.0f} s)"
        return None

    def _watch(self) -> None:
        while not self._stop.wait(self.poll_s):
            if self.failure is not None:
                continue
            reason = self.check()
            if reason is None:
                continue
            self.failure = reason
            log.error("collector failure: %s", reason)
            if self._wait_since is not None:
                signal.pthread_kill(threading.main_thread().ident, _INTERRUPT_SIGNAL)


def shutdown_with_timeout(shutdown: Callable[[], None], processes: Sequence = (), timeout_s: float = 15.0) -> bool:
    """Run ``shutdown`` in a thread; if it has not returned after ``timeout_s`` (a dead worker never
    answers), kill the worker ``processes`` directly. Returns True if ``shutdown`` finished."""
    done = threading.Event()
    errors: list[BaseException] = []

    def target():
        try:
            shutdown()
        except BaseException as err:  # noqa: BLE001 - reported below
            errors.append(err)
        finally:
            done.set()

    threading.Thread(target=target, name="collector-shutdown", daemon=True).start()
    finished = done.wait(timeout_s)
    if not finished:
        log.warning("collector shutdown did not return within %.0f s: killing its workers", timeout_s)
    for proc in processes:
        try:
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)
        except (ValueError, AttributeError):
            pass
    if errors:
        log.debug("collector shutdown raised %r", errors[0])
    return finished and not errors


__all__ = [
    "CollectorFailure",
    "CollectorWatchdog",
    "GracefulStop",
    "STOP_SIGNALS",
    "exit_status",
    "ignore_stop_signals",
    "shutdown_with_timeout",
]
