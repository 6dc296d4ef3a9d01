"""Prototype (stop 25): agent-sync's tracking halt holds the clock only in autonomy; while the
operator shares control the clock follows the operator (its estimate and lead)."""
import math
from teleprim.sharing import agents as A
_after, _margs = A._Agent._after_motion, A._Agent._motion_args
def after(self, position, dt, driven, lead_max):
    return _after(self, position, dt, driven, lead_max if self.autonomous else 0.0)
def margs(self, dt):
    a = _margs(self, dt)
    return None if a is None else a[:-1] + (math.nan,)
A.AgentSynchronized._after_motion = after
A.AgentSynchronized._motion_args = margs
