"""Ctrl-C during an OSQP solve reaches Python.

OSQP installs its own SIGINT handler for the duration of a solve (osqp/src/ctrlc.c):
a Ctrl-C then only ends that solve with the status "interrupted" and is never seen by
Python, so a run went on as if nothing had happened. The MPC hands it on.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from planner.mpc import LongitudinalMPC
from planner.settings import MPCSettings


def test_a_sigint_during_a_solve_raises_keyboard_interrupt() -> None:
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        pytest.skip("SIGINT is ignored in this process (a shell's background job): "
                    "no Ctrl-C to hand on")
    # tolerances no solve reaches: the solve runs until the signal ends it
    mpc = LongitudinalMPC(MPCSettings(horizon_steps=150, osqp_max_iter=2_000_000,
                                      osqp_eps=1e-300))
    n = mpc.N
    room = 60.0 + 20.0 * mpc.t_s[1:]
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt, match="OSQP solve interrupted"):
            mpc.solve(np.array([0.0, 25.0, 0.0]), 30.0, room, room - 10.0,
                      np.full(n, -np.inf))
    finally:
        timer.cancel()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
