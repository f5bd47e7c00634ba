"""Shared test scaffolding: analytic plants for the simulated rig, a scripted serial peer."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest

# The compiled simulator takes about a minute per variant to compile on a cold numba cache (a fresh
# checkout, CI). The session's first tests compile the 4-state RK45 kernel in this process; a second
# process compiles the others into the disk cache meanwhile, on the second core, and this process
# loads them from there when it first needs them (minutes later). Nothing depends on it: a kernel
# not yet cached is compiled here as before. PENDULUM_RIG_NO_WARMUP=1 turns it off.
_WARM = """
from model.integrate import simulate
from model.params import paper_params
p = paper_params()
simulate(p.with_effect("motor-inductance"), -9.0, t_span=(0, 0.1))
simulate(p, -9.0, t_span=(0, 0.1), method="DOP853")
simulate(p.with_effect("motor-inductance"), -9.0, t_span=(0, 0.1), method="DOP853")
"""
_warming: list[subprocess.Popen] = []


def pytest_sessionstart(session):
    if os.environ.get("PENDULUM_RIG_NO_WARMUP") or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    root = Path(__file__).resolve().parents[1]
    _warming.append(subprocess.Popen([sys.executable, "-c", _WARM], cwd=root, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL))


def pytest_sessionfinish(session, exitstatus):
    for proc in _warming:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


class AnalyticPlant:
    """A plant with closed-form motion, for the simulated rig.

    Crank: first order, tau * omega' = gain * u - omega (omega in rad/s, u in V),
    solved exactly over each block of constant u. Pendulum: a damped linear
    oscillator phi'' + 2 zeta wn phi' + wn^2 phi = 0, uncoupled from the crank.
    """

    def __init__(self, theta0=-math.pi / 2, omega0=-9.0, tau_s=0.2, gain=1.0, phi0=0.3, wn=7.6, zeta=0.02):
        self.theta, self.omega, self.t = theta0, omega0, 0.0
        self.theta0, self.omega0 = theta0, omega0
        self.tau, self.gain = tau_s, gain
        self.phi0, self.wn, self.zeta = phi0, wn, zeta

    def advance(self, t_s, u_V):
        t_s = np.asarray(t_s, dtype=float)
        w_inf = self.gain * u_V
        dt = t_s - self.t
        decay = np.exp(-dt / self.tau)
        theta = self.theta + w_inf * dt + (self.omega - w_inf) * self.tau * (1 - decay)
        self.theta, self.omega, self.t = float(theta[-1]), float(w_inf + (self.omega - w_inf) * decay[-1]), float(t_s[-1])
        return theta, self.phi_exact(t_s)

    def theta_exact_unpowered(self, t):
        """theta(t) from t = 0 if u was 0 all along, rad."""
        return self.theta0 + self.omega0 * self.tau * (1 - np.exp(-np.asarray(t) / self.tau))

    def phi_exact(self, t):
        """phi(t) from rest at phi0, rad."""
        t = np.asarray(t, dtype=float)
        a = self.zeta * self.wn
        wd = self.wn * math.sqrt(1 - self.zeta**2)
        return np.exp(-a * t) * (self.phi0 * np.cos(wd * t) + self.phi0 * a / wd * np.sin(wd * t))


@pytest.fixture
def analytic_plant():
    return AnalyticPlant()


class ScriptedPeer:
    """The far end of a pseudo-terminal that expects given lines and sends given replies.

    The way PyMeasure tests its drivers (``expected_protocol``), but through a real
    pseudo-terminal: ``pairs`` is a list of (line the driver must send, reply line or
    None). ``check()`` fails if a line differed, came in addition, or never came.
    """

    def __init__(self, pairs):
        self.pairs = list(pairs)
        self.received: list[str] = []
        self.mismatch: str | None = None
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        buf = b""
        os.set_blocking(self._master, False)
        while not self._stop.is_set():
            try:
                buf += os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                time.sleep(0.002)
                continue
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                text = line.decode()
                i = len(self.received)
                self.received.append(text)
                if i >= len(self.pairs):
                    self.mismatch = self.mismatch or f"unexpected extra line {text!r}"
                    continue
                sent, reply = self.pairs[i]
                if text != sent:
                    self.mismatch = self.mismatch or f"line {i}: expected {sent!r}, got {text!r}"
                elif reply is not None:
                    os.write(self._master, reply.encode() + b"\n")

    def check(self):
        time.sleep(0.05)  # let a stray last line arrive
        assert self.mismatch is None, self.mismatch
        assert self.received == [s for s, _ in self.pairs], "not every expected line was sent"

    def close(self):
        self._stop.set()
        self._thread.join(timeout=1)
        os.close(self._master)
        os.close(self._slave)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@pytest.fixture(scope="session")
def paper_recordings():
    """The paper's three runs simulated as recordings, once per session for each set of arguments.

    ``paper_recordings(duration_s, **kw)`` takes the arguments of
    :func:`tests.identify_helpers.paper_runs` and returns the same recordings
    (a tuple; recordings are not changed by the code that reads them) to every
    test module that asks for them, instead of each module simulating them again.
    """
    from tests.identify_helpers import paper_runs

    cache: dict = {}

    def get(duration_s: float, **kw):
        key = (float(duration_s), tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = tuple(paper_runs(duration_s, **kw))
        return cache[key]

    return get


@pytest.fixture(autouse=True)
def _sigint_handler_restored():
    """Each test leaves Ctrl-C's handler as it found it. `rig acquire` ignores SIGINT once its run is over
    (the report must finish); called in-process through CliRunner it would leave this process ignoring it,
    and every later subprocess inherits an ignored SIGINT (seen: `rig sim-device` and `rig replay` no longer
    stopped on Ctrl-C in the tests that ran after it)."""
    import signal
    previous = signal.getsignal(signal.SIGINT)
    yield
    signal.signal(signal.SIGINT, previous)


def ctrl_c_as_at_a_terminal() -> None:
    """``preexec_fn`` of a served rig's process: SIGINT at its default, as a terminal delivers it. A test run
    started in the background (``cmd &`` in a script, nohup) ignores SIGINT by POSIX rule, and an ignored
    signal is inherited through exec: the rig would never see the test's Ctrl-C (seen in fresh-clone runs)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def exit_after_ctrl_c(proc, bound_s: float = 60.0) -> str:
    """Send Ctrl-C to a served rig (started with ``-X faulthandler``) and return its stderr once it has exited;
    a process still running after ``bound_s`` fails the test with every thread's stack (SIGABRT makes the
    fault handler print them). communicate, not wait: it drains the pipes, whose filling would block the exit."""
    import signal
    import subprocess

    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=bound_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _, err = proc.communicate(timeout=30)
        pytest.fail(f"no exit within {bound_s:g} s of Ctrl-C; its stderr and threads:\n{err[-6000:]}")
    assert proc.returncode == 0, err
    return err
