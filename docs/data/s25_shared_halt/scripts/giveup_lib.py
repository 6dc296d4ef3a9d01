"""Prototype (stop 25, second): in autonomy a tracking halt lasts at most `retry` s; then the
clock goes on at the learned pace until the tracking error is back under the threshold."""
from teleprim.sharing import agents as A
_after = A.AgentSynchronized._after_motion
def after(self, position, dt, driven, lead_max):
    thr = self.tracking_threshold
    if self.autonomous and thr is not None and lead_max > thr:
        self._halted_for = getattr(self, "_halted_for", 0.0) + dt
        if self._halted_for > self.retry:
            lead_max = 0.0
    else:
        self._halted_for = 0.0
    return _after(self, position, dt, driven, lead_max)
A.AgentSynchronized._after_motion = after
