"""Prototype: agent-sync whose clock holds while the operator lags the band's progress
(the human-sync progress lag test), then runs bench/sharing_quality.py's main."""
import os, sys, runpy
import numpy as np
from teleprim.sharing import agents as A
from teleprim.numerics.compiled import LAG_PROGRESS

H, S = A.HumanSynchronized, A.AgentSynchronized
FRACTION = float(os.environ.get("GATE", "0.4"))
MAX_WAIT = float(os.environ.get("GATE_MAX_WAIT", "2.0"))

def _setup(self):
    self._lag_code = LAG_PROGRESS
    self.wait_for_operator = FRACTION
    self.max_wait = MAX_WAIT
    self._waited, self._gave_up, self.waiting = 0.0, False, False
    self._segments = None
    self._lag_memory = np.zeros((self.model.n_dofs, 7))
    self.gate_cycles = 0

_orig_start = S._start_clock
def _start_clock(self, position):
    _orig_start(self, position)
    _setup(self)
    H._start_lag_test(self, position)

_orig_adv = S._advance_clock
def _advance_clock(self, position, dt):
    lags = H.operator_lags(self, position)
    if not lags:
        self._waited, self._gave_up = 0.0, False
    elif not self._gave_up:
        self._waited += dt
        self._gave_up = self._waited > self.max_wait
    self.waiting = lags and not self._gave_up
    if self.waiting:
        self.gate_cycles += 1
        self._observe_clock(position, dt)
    else:
        _orig_adv(self, position, dt)

_orig_set = S.set_autonomous
def set_autonomous(self, autonomous):
    back = self.autonomous and not autonomous
    _orig_set(self, autonomous)
    if back and self._last is not None:
        H._start_lag_test(self, self._last)

S._start_clock = _start_clock
S._advance_clock = _advance_clock
S.set_autonomous = set_autonomous
S._segment_tables = H._segment_tables
S._progress = H._progress
S._start_lag_test = H._start_lag_test
S.compiled_cycles = lambda self, dt: None

sys.argv = [sys.argv[1]] + sys.argv[2:]
runpy.run_path(sys.argv[0], run_name="__main__")
